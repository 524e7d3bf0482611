"""The ``study simulate`` command: output folder contents, help texts and bad input.

Most runs call :func:`study.cli.main` in-process (fast, stderr captured by pytest); the help
texts and one bad-input case run as real subprocesses (``python -m suspension_study``) so that the
exit code and the absence of a traceback are those a user sees.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from suspension_study.study.cli import main
from suspension_study.study.infra.output import MARKER, claim_out

TIMESERIES_COLUMNS = (
    "t",
    "zs",
    "zu",
    "zr",
    "zs_dot",
    "zu_dot",
    "zs_ddot",
    "zu_ddot",
    "susp_defl",
    "tyre_defl",
    "force",
    "force_cmd",
    "p_L",
    "x_v",
    "i_v",
    "q_valve",
)
ACTUATOR_COLUMNS = ("force", "force_cmd", "p_L", "x_v", "i_v")
METRIC_KEYS = (
    "rms_body_acc",
    "peak_body_acc",
    "peak_body_disp",
    "rms_susp_defl",
    "peak_susp_defl",
    "rms_tyre_defl",
    "peak_tyre_defl",
    "lift_off_ratio",
    "lift_off_time",
    "peak_tyre_compression_ratio",
    "rms_dyn_tyre_load_ratio",
    "rattle_space_use",
    "final_body_offset",
    "rms_force",
    "peak_force",
    "iso2631_awk",
    "vdv",
)
OUTPUT_FILES = ("timeseries.parquet", "metrics.json", "manifest.json", "response.png")


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse errors and --help
            code = exc.code if isinstance(exc.code, int) else 1
    return int(code), out.getvalue(), err.getvalue()


def run_subprocess(argv: list[str], cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``python -m suspension_study ARGV`` with this interpreter."""
    return subprocess.run(
        [sys.executable, "-m", "suspension_study", *argv],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
        check=False,
    )


# ----------------------------------------------------------------- the three issue commands

ISSUE_COMMANDS = {
    "step": ["--road", "step", "--duration", "1"],
    "sine": ["--road", "sine", "--duration", "5"],
    "iso8608": [
        "--road",
        "iso8608",
        "--road-class",
        "C",
        "--speed",
        "20",
        "--seed",
        "1",
        "--duration",
        "1",
    ],
}


@pytest.fixture(scope="module")
def issue_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int, str]]:
    """Run each issue command once: {road: (out folder, exit code, stderr)}."""
    runs = {}
    for road, extra in ISSUE_COMMANDS.items():
        out = tmp_path_factory.mktemp("simulate") / f"passive_{road}"
        code, _, err = run_main(["simulate", "--controller", "passive", *extra, "--out", str(out)])
        runs[road] = (out, code, err)
    return runs


@pytest.mark.parametrize("road", list(ISSUE_COMMANDS))
def test_simulate_writes_the_four_files(issue_runs, road: str) -> None:
    out, code, err = issue_runs[road]
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir() if p.name != MARKER) == sorted(OUTPUT_FILES)
    assert not list(out.parent.glob(".*staging*")), "staging folder left behind"
    png = (out / "response.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 10_000


@pytest.mark.parametrize("road", list(ISSUE_COMMANDS))
def test_timeseries_columns_and_identities(issue_runs, road: str) -> None:
    """Columns present, passive actuator columns all zero, deflections are differences.

    susp_defl and tyre_defl are compared exactly: each is one IEEE subtraction of the same
    two doubles, in CasADi and in numpy alike.
    """
    out, code, err = issue_runs[road]
    assert code == 0, err
    df = pd.read_parquet(out / "timeseries.parquet")
    missing = [c for c in TIMESERIES_COLUMNS if c not in df.columns]
    assert not missing
    duration = float(ISSUE_COMMANDS[road][ISSUE_COMMANDS[road].index("--duration") + 1])
    assert len(df) == round(duration / 1e-3)
    # sample spacing 1 ms, to 1e-12 s (arange(N) * dt rounding only)
    np.testing.assert_allclose(np.diff(df["t"]), 1e-3, rtol=0, atol=1e-12)
    assert df["t"].iloc[0] == 0.0
    for col in ACTUATOR_COLUMNS:
        assert np.all(df[col].to_numpy() == 0.0), col
    np.testing.assert_array_equal(df["susp_defl"], df["zs"] - df["zu"])
    np.testing.assert_array_equal(df["tyre_defl"], df["zu"] - df["zr"])
    assert np.all(np.isfinite(df[list(TIMESERIES_COLUMNS)].to_numpy()))
    assert df["zr"].iloc[0] == 0.0 and np.max(np.abs(df["zs"])) > 1e-3  # the car moved


def test_road_column_is_the_requested_road(issue_runs) -> None:
    """zr of the step and sine runs equals the closed-form road (defaults 6 cm at 0.5 s;
    5 cm, 3 Hz from 0 s), to 1e-12 m (float rounding of the sine argument only)."""
    step = pd.read_parquet(issue_runs["step"][0] / "timeseries.parquet")
    np.testing.assert_array_equal(step["zr"], np.where(step["t"] >= 0.5 - 1e-12, 0.06, 0.0))
    sine = pd.read_parquet(issue_runs["sine"][0] / "timeseries.parquet")
    expected = 0.05 * np.sin(2 * np.pi * 3.0 * sine["t"])
    np.testing.assert_allclose(sine["zr"], expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("road", list(ISSUE_COMMANDS))
def test_metrics_json(issue_runs, road: str) -> None:
    """All metric keys, finite; peaks agree with the time series (max |.|, exact up to
    the float64 round trip through JSON and parquet: 1e-12 relative); zero force (passive)."""
    out, code, err = issue_runs[road]
    assert code == 0, err
    metrics = json.loads((out / "metrics.json").read_text())
    missing = [k for k in METRIC_KEYS if k not in metrics]
    assert not missing
    for key in METRIC_KEYS:
        assert isinstance(metrics[key], (int, float)) and math.isfinite(metrics[key]), key
    assert metrics["rms_force"] == 0.0 and metrics["peak_force"] == 0.0
    df = pd.read_parquet(out / "timeseries.parquet")
    assert metrics["peak_body_disp"] == pytest.approx(np.max(np.abs(df["zs"])), rel=1e-12)
    assert metrics["peak_susp_defl"] == pytest.approx(np.max(np.abs(df["susp_defl"])), rel=1e-12)
    assert metrics["peak_tyre_defl"] == pytest.approx(np.max(np.abs(df["tyre_defl"])), rel=1e-12)


@pytest.mark.parametrize("road", list(ISSUE_COMMANDS))
def test_manifest_json(issue_runs, road: str) -> None:
    out, code, err = issue_runs[road]
    assert code == 0, err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["command"] == "simulate"
    args = manifest["arguments"]
    assert args["controller"] == "passive" and args["road"] == road
    assert args["params"] == "paper"
    assert manifest["settings"]["params"]["name"] == "paper"  # the parameter set used
    assert manifest["seed"] == (1 if road == "iso8608" else None)
    versions = manifest["versions"]
    for pkg in ("python", "casadi", "numpy"):
        assert isinstance(versions.get(pkg), str) and versions[pkg], pkg
    assert isinstance(manifest["wall_s"], (int, float)) and manifest["wall_s"] >= 0.0


# ------------------------------------------------------------------------------- help texts


def _flat(text: str) -> str:
    return " ".join(text.split())


def test_top_level_help_mentions_units() -> None:
    proc = run_subprocess(["--help"])
    assert proc.returncode == 0, proc.stderr
    text = _flat(proc.stdout)
    assert "simulate" in text
    assert "SI units" in text


def test_simulate_help_mentions_units() -> None:
    proc = run_subprocess(["simulate", "--help"])
    assert proc.returncode == 0, proc.stderr
    text = _flat(proc.stdout)
    assert "--out" in text
    assert re.search(r"time, s\b", text), "seconds"  # --duration
    assert re.search(r"period.*, s\b", text), "seconds"  # --dt
    assert re.search(r"height, m\b", text), "metres"  # --height
    for unit in ("Hz", "m/s", "SI units"):
        assert unit in text, unit


# ------------------------------------------------------------------------------ bad input


def _write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


#: (case id, extra arguments (a callable of the tmp folder), field the message must name)
BAD_INPUT = [
    ("unknown-controller", lambda d: ["--controller", "bogus"], r"--controller"),
    ("unknown-road", lambda d: ["--road", "bogus"], r"--road"),
    ("duration-zero", lambda d: ["--duration", "0"], r"--duration"),
    ("duration-negative", lambda d: ["--duration", "-1"], r"--duration"),
    ("dt-zero", lambda d: ["--dt", "0"], r"--dt"),
    ("dt-nan", lambda d: ["--dt", "nan"], r"--dt"),
    (
        "params-unknown-name",
        lambda d: ["--params", _write(d / "unknown.toml", "m_z = 300.0\n")],
        r"\bm_z\b",
    ),
    (
        "params-negative-mass",
        lambda d: ["--params", _write(d / "negative.toml", "m_s = -1\n")],
        r"\bm_s\b",
    ),
    ("params-nan-mass", lambda d: ["--params", _write(d / "nan.toml", "m_s = nan\n")], r"\bm_s\b"),
    (
        "params-broken-toml",
        lambda d: ["--params", _write(d / "broken.toml", "m_s = = 3\n[params\n")],
        r"\bparams\b",
    ),
    ("params-missing-file", lambda d: ["--params", str(d / "missing.toml")], r"\bparams\b"),
    ("road-class-z", lambda d: ["--road", "iso8608", "--road-class", "Z"], r"road[_-]class"),
    ("amplitude-on-step", lambda d: ["--road", "step", "--amplitude", "0.1"], r"amplitude"),
]


def _assert_one_line_error(err: str, field: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert re.search(field, lines[0]), lines[0]


@pytest.mark.parametrize(("case", "extra", "field"), BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(
    tmp_path: Path, case: str, extra, field: str
) -> None:
    out = tmp_path / "out"
    argv = ["simulate", "--duration", "1", *extra(tmp_path), "--out", str(out)]
    code, _, err = run_main(argv)
    assert code == 2, (case, err)
    _assert_one_line_error(err, field)
    assert not out.exists()
    assert not list(tmp_path.glob(".out*")), "staging folder left behind"


def test_bad_input_in_a_real_process_has_no_traceback(tmp_path: Path) -> None:
    """The same contract when the command runs as its own process (TOML nan for m_s)."""
    params = _write(tmp_path / "nan.toml", "m_s = nan\n")
    out = tmp_path / "out"
    proc = run_subprocess(["simulate", "--params", params, "--duration", "1", "--out", str(out)])
    assert proc.returncode == 2, proc.stderr
    _assert_one_line_error(proc.stderr, r"\bm_s\b")
    assert not out.exists()


# --------------------------------------------------------- diverged runs and bad input per command

#: Supply pressure 1e4 Pa (1/1000 of the paper's): the actuator's load pressure passes
#: 10 P_s within 20 ms (force-tracking) or 0.5 s (skyhook on the step), which
#: models.simulator declares diverged. The RK4 sub-step check (linearised at rest) accepts
#: this plant, so the run starts and fails mid-way: a failed run, exit 1.
LOW_SUPPLY = "P_s = 1e4\n"

#: Each command that simulates, with arguments for a short run.
SIMULATING_COMMANDS = {
    "simulate": ["simulate", "--controller", "skyhook", "--road", "step", "--duration", "1"],
    "compare": ["compare", "--road", "step", "--duration", "1"],
    "force-tracking": ["force-tracking", "--duration", "2"],
    "export": ["export", "--controller", "skyhook", "--no-compile"],
}


@pytest.mark.parametrize("command", list(SIMULATING_COMMANDS))
def test_diverged_simulation_exits_1_and_writes_nothing(tmp_path: Path, command: str) -> None:
    """A run that diverges: exit 1, one line 'failed: ... diverged at t = ...', no output."""
    params = _write(tmp_path / "lowps.toml", LOW_SUPPLY)
    out = tmp_path / "out"
    argv = [*SIMULATING_COMMANDS[command], "--params", params, "--no-jit", "--out", str(out)]
    code, _, err = run_main(argv)
    assert code == 1, err
    _assert_one_line_error(err, rf"^study {command}: failed: .*diverged at t = ")
    assert not out.exists()
    assert not list(tmp_path.glob(".out*")), "staging folder left behind"


def test_diverged_tuning_exits_1_and_writes_no_gains(tmp_path: Path) -> None:
    """study optimize where every scenario diverges: exit 1, the failure is reported with
    its status in result.json (never as gains), and no gains.toml is written."""
    params = _write(tmp_path / "lowps.toml", LOW_SUPPLY)
    out = tmp_path / "out"
    argv = ["optimize", "--controller", "skyhook", "--tune", "c_sky", "--duration", "1",
            "--max-iter", "1", "--quiet", "--params", params, "--no-jit", "--nominal-margins",
            "--out", str(out)]  # fmt: skip
    code, _, err = run_main(argv)
    assert code == 1, err
    result = json.loads((out / "result.json").read_text())["controllers"]["skyhook"]
    assert result["success"] is False and result["status"]
    assert not (out / "gains.toml").exists()


#: Bad input for compare and force-tracking: (case, extra arguments, field named).
BAD_INPUT_OTHER = [
    ("compare", "duration-zero", lambda d: ["--duration", "0"], r"--duration"),
    ("compare", "unknown-road", lambda d: ["--road", "bogus"], r"--road"),
    (
        "compare",
        "params-negative-mass",
        lambda d: ["--params", _write(d / "negative.toml", "m_s = -1\n")],
        r"\bm_s\b",
    ),
    ("force-tracking", "duration-negative", lambda d: ["--duration", "-1"], r"--duration"),
    ("force-tracking", "settle-beyond-run", lambda d: ["--duration", "1"], r"settle"),
    ("force-tracking", "dt-nan", lambda d: ["--dt", "nan"], r"--dt"),
    (
        "force-tracking",
        "params-nan-mass",
        lambda d: ["--params", _write(d / "nan.toml", "m_s = nan\n")],
        r"\bm_s\b",
    ),
]


@pytest.mark.parametrize(
    ("command", "case", "extra", "field"),
    BAD_INPUT_OTHER,
    ids=[f"{c[0]}-{c[1]}" for c in BAD_INPUT_OTHER],
)
def test_compare_and_force_tracking_bad_input_exits_2(
    tmp_path: Path, command: str, case: str, extra, field: str
) -> None:
    out = tmp_path / "out"
    code, _, err = run_main([command, *extra(tmp_path), "--out", str(out)])
    assert code == 2, (case, err)
    _assert_one_line_error(err, field)
    assert not out.exists()
    assert not list(tmp_path.glob(".out*")), "staging folder left behind"


def test_failed_commands_keep_the_users_files(tmp_path: Path) -> None:
    """An existing output folder keeps a user's file after a bad-input failure (exit 2) and
    after a run that fails inside the output stage (a 20 ms RK4 step is refused for the
    hydraulic plant), and receives no partial output."""
    out = tmp_path / "out"
    claim_out(out, "simulate").adopt()  # an output folder of this tool, still empty
    mine = out / "notes.txt"
    mine.write_text("keep me\n")

    bad = _write(tmp_path / "negative.toml", "m_s = -1\n")
    code, _, err = run_main(["simulate", "--params", bad, "--duration", "1", "--out", str(out)])
    assert code == 2, err
    assert sorted(p.name for p in out.iterdir() if p.name != MARKER) == ["notes.txt"]
    assert mine.read_text() == "keep me\n"

    argv = [
        "simulate",
        "--controller",
        "skyhook",
        "--dt",
        "0.02",
        "--substeps",
        "1",
        "--duration",
        "1",
        "--no-jit",
        "--out",
        str(out),
    ]
    code, _, err = run_main(argv)
    # A refused sub-step is bad input (exit 2, study.runs.run_controller raises UserError
    # before simulating); an exit 1 here would report the user's setting as a failed run.
    assert code == 2, err
    _assert_one_line_error(err, r"substeps")
    assert sorted(p.name for p in out.iterdir() if p.name != MARKER) == ["notes.txt"]
    assert mine.read_text() == "keep me\n"
    assert not list(tmp_path.glob(".out*")), "staging folder left behind"


# ------------------------------------------------------------------ the CLI as a thin shell

STUDY = Path(__file__).resolve().parents[1] / "study" / "cli"
#: Command modules that are thin shells over suspension_study.api (cmd_report, cmd_results
#: and cmd_run call the study layer's own entry points: build_report, write_results,
#: run_study).
API_SHELLS = (
    "cmd_simulate",
    "cmd_compare",
    "cmd_force_tracking",
    "cmd_linear",
    "cmd_montecarlo",
    "cmd_export",
    "cmd_sweep",
    "cmd_identify",
    "cmd_optimize",
)


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, as written (``from a.b import c`` gives a.b and a.b.c)."""
    import ast

    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = "." * node.level + (node.module or "")
            names.add(base)
            names.update(f"{base}.{a.name}" for a in node.names)
    return names


def test_no_command_imports_another_command_or_the_cli() -> None:
    commands = sorted(STUDY.glob("cmd_*.py"))
    assert len(commands) >= 12
    for path in commands:
        bad = sorted(
            n for n in _imports(path) if re.search(r"(^|\.)(cmd_\w+|cli)$", n) or n.startswith(".")
        )
        assert not bad, f"{path.name} imports {bad}"


def test_the_shell_commands_call_the_public_api() -> None:
    """Each of these commands reaches the computation through suspension_study.api only:
    it imports the API and none of the orchestration it used to hold (simulation,
    linearisation, Monte Carlo execution, C export, identification)."""
    orchestration = {
        "suspension_study.study.runs.run_controller",
        "suspension_study.models.catalog.make_loop",
        "suspension_study.models.linearize.linearise",
        "suspension_study.study.montecarlo.run_montecarlo",
        "suspension_study.study.linear_analysis.run_linear",
        "suspension_study.study.export.run.export_controller",
        "suspension_study.study.sweep.run_sweep",
        "suspension_study.study.force_tracking.run_force_tracking",
        "suspension_study.optimizers.identify.identify",
        "suspension_study.study.identification.run_identification",
        "suspension_study.study.optimize_run.run_optimize",
        "suspension_study.study.tuning.tune_many",
        "suspension_study.study.tuning.tune_one",
    }
    for name in API_SHELLS:
        found = _imports(STUDY / f"{name}.py")
        assert "suspension_study.api" in found, name
        assert not found & orchestration, f"{name} imports {sorted(found & orchestration)}"


def test_one_subcommand_parser_is_the_full_parsers_subparser():
    """A command line naming a subcommand is parsed by a parser holding that subcommand alone
    (study/cli/root.py imports its module only): its help and its defaults are the full
    parser's."""
    from suspension_study.study import cli

    full = cli.subcommands()
    assert list(full) == list(cli.COMMANDS)
    for name in cli.COMMANDS:
        alone = cli.build_parser(name)
        (action,) = (a for a in alone._actions if isinstance(a, argparse._SubParsersAction))
        assert list(action.choices) == [name]
        assert action.choices[name].format_help() == full[name].format_help()


def test_the_console_script_loads_nothing_heavy_before_its_signal_handlers():
    """Importing the entry point (done before the handlers are installed) loads neither
    CasADi, numpy nor the composition root: a Ctrl-C during the slow imports that follow is
    then the handlers' one line, never a traceback."""
    code = (
        "import sys; import suspension_study.study.cli.entry; "
        "print(sorted(m for m in ('casadi', 'numpy', 'pandas', "
        "'suspension_study.study.cli.root', 'suspension_study.models') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.strip()
    assert out == "[]", out


def test_study_report_does_not_load_the_other_commands():
    code = (
        "import sys; from suspension_study.study import cli; "
        "cli._parser_for(['report', '--from', 'x']); "
        "print(sorted(m for m in sys.modules if m.startswith('suspension_study.study.cli.cmd_'))); "
        "print('suspension_study.api' in sys.modules, 'control' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split("\n")
    assert out[0] == "['suspension_study.study.cli.cmd_report']", out
    assert out[1] == "False False", out
