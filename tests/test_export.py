"""Tests of ``study export``: generated C == Python/CasADi controller, operation counts, errors.

The equality check is independent of the export module's own check: the test compiles the
written C files itself with the system C compiler, runs the written test program on the
recorded ``inputs.csv`` and compares its outputs with the Python controller stepped one call
at a time (``Controller.step(xc, y, ref, g)``, the Function used inside the closed loop) over
the same inputs, at 1e-12 relative per signal (``max|c - py| / max|py|``), learning included.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import numpy as np
import pytest

from suspension_study.models import fuzzy
from suspension_study.models.catalog import make_controller
from suspension_study.models.parameters import get_params
from suspension_study.study.cli import main
from suspension_study.study.export import codegen as ex

CONTROLLERS = ("lqr", "skyhook", "hinf", "lqg", "af", "af-afc")
STEPS = 300  # 0.3 s at 1 kHz: three road periods, enough for the learning to move
COMPILER = ex.find_compiler()
#: Functions of <math.h> the generated code may call (anything else is a dependency).
LIBM = {"exp", "log", "sqrt", "tanh", "pow", "fmin", "fmax", "fabs", "sin", "cos", "tan"}
needs_cc = pytest.mark.skipif(COMPILER is None, reason="no C compiler (gcc, cc, clang, $CC)")

#: A tuned-looking gains file (values differ from the defaults so that baking is visible).
GAINS_TOML = """
[meta]
params = "paper"

[af-afc.gains]
K_e = 15.0
K_de = 0.5
alpha_1 = 0.02
alpha_2 = 0.03
Ki = 5.0

[af.gains]
K_e = 12.0
alpha_1 = 0.02

[skyhook.gains]
c_sky = 3000.0

[lqr.gains]
Kp = 1.5

[hinf.gains]
rho = 0.2

[lqg.gains]
Kp = 0.3
"""


def _export(tmp: Path, name: str, *extra: str) -> tuple[int, Path]:
    out = tmp / f"export_{name}"
    argv = ["export", "--controller", name, "--out", str(out), "--no-jit"]
    argv += ["--steps", str(STEPS), "--no-compare", "--min-time", "0.02", *extra]
    return main(argv), out


@pytest.fixture(scope="module")
def gains_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gains") / "gains.toml"
    path.write_text(GAINS_TOML)
    return path


@pytest.fixture(scope="module")
def exports(tmp_path_factory: pytest.TempPathFactory, gains_file: Path) -> dict[str, Path]:
    """One export per controller (compiled, checked and timed by the command itself)."""
    if COMPILER is None:
        pytest.skip("no C compiler (gcc, cc, clang, $CC)")
    tmp = tmp_path_factory.mktemp("exports")
    folders = {}
    for name in CONTROLLERS:
        rc, out = _export(tmp, name, "--gains", str(gains_file))
        assert rc == 0, name
        folders[name] = out
    return folders


def _python_reference(name: str, gains: dict, inputs: np.ndarray) -> np.ndarray:
    """The Python/CasADi controller stepped call by call over ``inputs`` (y..., ref)."""
    c = make_controller(name, get_params("paper"), 1e-3)
    g = c.gain_vector(gains)
    xc = c.x0.copy()
    rows = []
    for row in inputs:
        xn, u, aux = c.step(xc, row[:-1], row[-1], g)
        xn = np.array(xn).ravel()
        rows.append(np.concatenate([xn, np.array(u).ravel(), np.array(aux).ravel()]))
        xc = xn
    return np.array(rows)


@needs_cc
@pytest.mark.parametrize("name", CONTROLLERS)
def test_compiled_c_equals_python_controller(
    name: str, exports: dict[str, Path], tmp_path: Path
) -> None:
    """Compile the written files, replay inputs.csv, compare with Python to 1e-12 relative."""
    folder = exports[name]
    stem = ex.stem_of(name)
    exe = tmp_path / f"test_{stem}"
    cmd = [COMPILER, *ex.CFLAGS, "-I", str(folder), "-o", str(exe)]
    cmd += [str(folder / f"test_{stem}.c"), str(folder / f"{stem}.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    outputs = tmp_path / "outputs.csv"
    proc = subprocess.run(
        [str(exe), str(folder / "inputs.csv"), str(outputs), "-", "0"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    inputs = np.loadtxt(folder / "inputs.csv", delimiter=",", comments="#", ndmin=2)
    assert inputs.shape == (STEPS, len(ex.input_names()))
    c_out = np.loadtxt(outputs, delimiter=",", comments="#", ndmin=2)
    gains = tomllib.loads(GAINS_TOML).get(name, {}).get("gains", {})
    py_out = _python_reference(name, gains, inputs)
    assert c_out.shape == py_out.shape
    rel = np.max(np.abs(c_out - py_out), axis=0) / np.maximum(
        np.max(np.abs(py_out), axis=0), 1e-300
    )
    assert np.all(rel <= 1e-12), (name, float(np.max(rel)))
    # the run exercises the controller: the current command moves, and AF/AF-AFC learn
    nxc = make_controller(name, get_params("paper")).nxc
    assert np.ptp(py_out[:, nxc]) > 0
    if name in ("af", "af-afc"):
        theta = py_out[:, : fuzzy.n_theta(9, 2)]
        assert np.max(np.abs(theta[-1] - theta[0])) > 1e-6


@needs_cc
@pytest.mark.parametrize("name", CONTROLLERS)
def test_export_check_timing_and_files(name: str, exports: dict[str, Path]) -> None:
    """The command's own check passed, it timed the step, and the files are self-contained."""
    folder = exports[name]
    stem = ex.stem_of(name)
    cost = json.loads((folder / "cost.json").read_text())
    assert cost["check"]["passed"] and cost["check"]["max_rel_err"] <= 1e-12
    assert cost["check"]["steps"] == STEPS
    row = next(r for r in cost["cost"] if r["controller"] == name)
    assert row["ns_per_step_median"] > 0 and row["ops"]["flops"] > 0
    c_text = (folder / f"{stem}.c").read_text()
    h_text = (folder / f"{stem}.h").read_text()
    assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", c_text)
    includes = set(re.findall(r'#include\s*[<"]([^>"]+)[>"]', c_text + h_text))
    assert includes <= {"math.h", f"{stem}.h"}
    assert f"int {stem}_step(const double xc[" in h_text
    # compiled alone (strict C99), the step needs nothing but libm
    obj = folder.parent / f"{stem}.o"
    strict = [COMPILER, "-std=c99", "-pedantic", "-Wall", "-O2", "-c"]
    subprocess.run(
        [*strict, str(folder / f"{stem}.c"), "-o", str(obj)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    nm = shutil.which("nm")
    if nm:
        undefined = subprocess.run([nm, "-u", str(obj)], capture_output=True, text=True).stdout
        symbols = {ln.split()[-1] for ln in undefined.splitlines() if ln.strip()}
        assert symbols <= LIBM, symbols
    readme = (folder / "README.md").read_text()
    for text in ("1000 Hz", "| zs_ddot | m/s^2 |", "State layout", "ns/step (median)", "sz_w"):
        assert text in readme, text
    assert not (folder / f"test_{stem}").exists()  # no binary left in the output folder
    # the tuned gains are baked in
    gains = tomllib.loads(GAINS_TOML).get(name, {}).get("gains", {})
    for k, v in gains.items():
        assert cost["gains"][k] == v


def test_operation_counts_order() -> None:
    """Counts from the expression graph: all > 0, af-afc > af > skyhook, CSE never adds."""
    p = get_params("paper")
    ops = {}
    for name in CONTROLLERS:
        e = ex.bake(make_controller(name, p))
        ops[name] = ex.count_ops(e.function)
        graph = ex.count_ops(e.graph_function)
        assert 0 < ops[name].flops <= graph.flops
        assert ops[name].total <= graph.total
    assert ops["af-afc"].flops > ops["af"].flops > ops["skyhook"].flops
    assert ops["af-afc"].transcendental["exp"] == 18  # 2 fuzzy systems x 9 rules, once each
    assert "exp" not in ops["skyhook"].transcendental


def _one_line_error(capsys: pytest.CaptureFixture[str], rc: int, *words: str) -> str:
    err = capsys.readouterr().err
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    ("controller", "words"),
    [("nonsense", ("controller", "nonsense", "allowed")), ("passive", ("controller", "passive"))],
)
def test_bad_controller(
    controller: str, words: tuple[str, ...], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(["export", "--controller", controller, "--out", str(tmp_path / "o")])
    _one_line_error(capsys, rc, *words)
    assert not (tmp_path / "o").exists()


def test_gains_file_for_another_controller(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text('[meta]\nparams = "paper"\n\n[lqr.gains]\nKp = 2.0\n')
    rc = main(
        ["export", "--controller", "af-afc", "--gains", str(gains), "--out", str(tmp_path / "o")]
    )
    _one_line_error(capsys, rc, "gains", "af-afc", "lqr")
    assert not (tmp_path / "o").exists()


def test_gains_file_for_another_parameter_set(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text('[meta]\nparams = "alleyne1995"\n\n[af.gains]\nK_e = 12.0\n')
    argv = ["export", "--controller", "af", "--gains", str(gains), "--out", str(tmp_path / "o")]
    _one_line_error(capsys, main([*argv, "--params", "paper"]), "gains", "alleyne1995", "paper")
    assert not (tmp_path / "o").exists()


def test_unknown_gain_name(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text("[skyhook.gains]\nc_skyy = 12.0\n")
    argv = ["export", "--controller", "skyhook", "--gains", str(gains)]
    _one_line_error(capsys, main([*argv, "--out", str(tmp_path / "o")]), "c_skyy", "skyhook")


def test_non_empty_out_folder_needs_force(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    argv = ["export", "--controller", "skyhook", "--out", str(out), "--no-jit"]
    argv += ["--steps", "50", "--no-compile"]
    _one_line_error(capsys, main(argv), "out", "--force")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    assert main([*argv, "--force"]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"notes.txt", "skyhook_controller.c", "skyhook_controller.h", "README.md"} <= names
    cost = json.loads((out / "cost.json").read_text())
    assert cost["check"] is None  # --no-compile
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([*argv[:4], str(empty), *argv[5:]]) == 0  # an empty folder is fine
