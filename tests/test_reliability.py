"""Nothing lost, nothing misreported (issue 17): bad inputs, damaged files, output folders.

Each case is one the issue found getting through. Most run the command line in-process
(``cli.main`` returns the exit code the process would have; stderr is captured), the ones
about tracebacks and process behaviour run as real subprocesses. A refusal is always: exit
2, one line naming the option or file, nothing written.
"""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from suspension_study.study import cli
from suspension_study.study.errors import UserError
from suspension_study.study.infra import gainsfile, output

ROOT = Path(__file__).resolve().parents[1]


def run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse refusals end the process with exit 2
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def run_subprocess(argv: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "suspension_study", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def one_error_line(err: str, starts: str) -> str:
    """The single stderr line of a refusal; it must start with ``starts`` after the prefix."""
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    msg = lines[0].split(": error: ", 1)[-1]
    assert msg.startswith(starts), lines[0]
    return msg


def as_earlier_run(folder: Path, command: str) -> None:
    """Mark ``folder``'s files as written by an earlier run of ``command`` (the marker a run
    of this tool leaves), for tests that build that earlier run by hand."""
    files = [str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()]
    output.claim_out(folder, command, force=True, notes=False).adopt(files=files)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


SIM = ["simulate", "--no-jit", "--duration", "1"]


# ------------------------------------------------------------- messages name the option


@pytest.mark.parametrize(
    ("args", "starts", "mentions"),
    [
        # aliasing: 999 Hz sampled at 1 kHz would run as 1 Hz
        (["--road", "sine", "--frequency", "999"], "frequency:", "Nyquist"),
        (["--road", "sine", "--frequency", "500"], "frequency:", "Nyquist"),
        # an event after the end of the run: all-zero metrics without a word
        (["--road", "step", "--road-start", "10"], "road-start:", "--duration"),
        (["--road", "bump", "--road-start", "1.5"], "road-start:", "--duration"),
        (["--road", "sine", "--road-start", "3.5"], "road-start:", "--duration"),
        # the internal names n_max and fade were blamed
        (["--road", "iso8608", "--speed", "1e300"], "speed:", "Nyquist"),
        (["--road", "bump", "--speed", "1e300"], "speed:", "sample"),
        (["--road", "iso8608", "--duration", "0.2"], "duration:", "fade-in"),
    ],
)
def test_road_refusals_name_the_option(tmp_path, args, starts, mentions) -> None:
    out = tmp_path / "out"
    duration = [] if "--duration" in args else ["--duration", "1"]
    code, _, err = run_main(["simulate", "--no-jit", *duration, *args, "--out", str(out)])
    assert code == 2, err
    assert mentions in one_error_line(err, starts)
    assert not out.exists()
    assert not list(tmp_path.iterdir())  # no staging left either


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["simulate", "--substeps", "1000000000"], "--substeps"),
        (["simulate", "--seed", "-1", "--road", "iso8608"], "--seed"),
        (["simulate", "--duration", "1e6"], "duration:"),
        (["optimize", "--max-iter", "2147483648"], "--max-iter"),
        (["optimize", "--starts", "2", "--seed", "-1"], "--seed"),
        (["optimize", "--duration", "5000"], "duration:"),
        (["montecarlo", "--n", "1000000000"], "n:"),
        (["montecarlo", "--n", "4", "--seed", "-1"], "--seed"),
    ],
)
def test_sizes_are_checked_before_anything_is_allocated(tmp_path, argv, option) -> None:
    """One line naming the option, at once (the 1e9 cases used to allocate 74.5 GiB or
    run out of memory); the test would time out or be killed if anything were allocated."""
    out = tmp_path / "out"
    t0 = time.monotonic()
    code, _, err = run_main([*argv, "--out", str(out)])
    assert code == 2, err
    line = err.strip().splitlines()
    assert len(line) == 1 and option in line[0], err
    assert time.monotonic() - t0 < 30  # generous: refusals come before any model is built
    assert not out.exists()


def test_gain_far_outside_its_tuning_range_is_warned(tmp_path) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text("[skyhook.gains]\nc_sky = 1e12\n")
    code, _, err = run_main(
        [*SIM, "--controller", "skyhook", "--gains", str(gains), "--out", str(tmp_path / "o")]
    )
    warnings = [ln for ln in err.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "gains.skyhook.c_sky" in warnings[0], err
    assert "tuning range" in warnings[0]
    assert code in (0, 1)  # it may diverge; either way it is not silent


def test_current_limit_above_the_valve_names_the_gain(tmp_path) -> None:
    """i_max = 1e9 in a gains file used to be blamed on --substeps."""
    gains = tmp_path / "g.toml"
    gains.write_text("[af-afc.gains]\ni_max = 1e9\n")
    code, _, err = run_main(
        [*SIM, "--controller", "af-afc", "--gains", str(gains), "--out", str(tmp_path / "o")]
    )
    assert code == 2
    msg = one_error_line(err, "gains.af-afc.i_max:")
    assert "substeps" not in msg and "current limit" in msg


@pytest.mark.parametrize(
    ("text", "starts"),
    [
        ("m_s = 1e-300\n", "params.m_s:"),  # overflowed the RK4 check to NaN, then diverged
        ("i_max = 1e9\n", "params.i_max:"),
        ("k_t = 1e300\n", "params.k_t:"),
    ],
)
def test_implausible_parameters_are_parameter_errors(tmp_path, text, starts) -> None:
    params = tmp_path / "p.toml"
    params.write_text(text)
    code, _, err = run_main([*SIM, "--params", str(params), "--out", str(tmp_path / "o")])
    assert code == 2, err
    assert "plausible range" in one_error_line(err, starts)
    assert "RuntimeWarning" not in err


def test_misspelled_gains_section_is_an_error(tmp_path) -> None:
    gains = tmp_path / "g.toml"
    gains.write_text("[sky-hook.gains]\nc_sky = 2000.0\n")
    code, _, err = run_main(
        [*SIM, "--controller", "skyhook", "--gains", str(gains), "--out", str(tmp_path / "o")]
    )
    assert code == 2
    msg = one_error_line(err, "gains.sky-hook:")
    assert "skyhook" in msg.split("allowed:")[1]  # the allowed controllers are listed


# ------------------------------------------------------- every file read is validated


def test_binary_files_are_one_line_errors_in_a_real_process(tmp_path) -> None:
    blob = tmp_path / "blob.toml"
    blob.write_bytes(bytes(range(256)) * 4)
    proc = run_subprocess(
        ["simulate", "--params", str(blob), "--duration", "1", "--out", str(tmp_path / "o")]
    )
    assert proc.returncode == 2, proc.stderr
    assert "blob.toml" in one_error_line(proc.stderr, "params:")


@pytest.mark.parametrize(
    ("flag", "starts"), [("--params", "params:"), ("--gains", "gains:"), ("--config", "config:")]
)
def test_binary_toml_inputs(tmp_path, flag, starts) -> None:
    blob = tmp_path / "blob.toml"
    blob.write_bytes(b"\xff\xfe\x00binary\x00" * 50)
    cmd = "optimize" if flag == "--config" else "simulate"
    code, _, err = run_main([cmd, flag, str(blob), "--out", str(tmp_path / "o")])
    assert code == 2
    assert "blob.toml" in one_error_line(err, starts)


@pytest.mark.parametrize(
    "content", [b"[1, 2, 3]\n", b"\x00\x01\xff binary", b'{"format": 5}', b'"text"']
)
def test_damaged_montecarlo_run_json_on_resume(tmp_path, content) -> None:
    out = tmp_path / "mc"
    out.mkdir()
    (out / "run.json").write_bytes(content)
    code, _, err = run_main(
        ["montecarlo", "--n", "4", "--duration", "1", "--resume", "--out", str(out)]
    )
    assert code == 2, err
    assert "run.json" in one_error_line(err, "resume:")


def test_damaged_manifests_become_report_notes_not_exceptions(tmp_path) -> None:
    from suspension_study.reports.loader import load_study

    bad = {
        "compare": {"command": "compare", "settings": 5, "arguments": [1], "road": "x"},
        "optimize": {"command": "optimize", "settings": {"params": 3}},
    }
    for name, manifest in bad.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps(manifest))
    (tmp_path / "compare" / "metrics.json").write_text(json.dumps({"passive": 3}))
    (tmp_path / "optimize" / "result.json").write_text(json.dumps({"controllers": [1]}))
    (tmp_path / "run.json").write_text("[1, 2]")
    study = load_study(tmp_path)
    for f in study.folders:  # the properties the report uses must not raise
        assert isinstance(f.params, dict) and isinstance(f.arguments, dict)
        assert isinstance(f.command_line, str)
    text = "\n".join(study.notes)
    assert "'settings' must be a JSON object" in text
    assert "settings.params" in text
    assert "metrics.json" in text and "result.json" in text
    assert study.run_record is None


def test_damaged_manifest_in_out_is_refused(tmp_path) -> None:
    out = tmp_path / "o"
    out.mkdir()
    (out / "manifest.json").write_text("[1]")
    code, _, err = run_main([*SIM, "--out", str(out)])
    assert code == 2
    assert "manifest.json" in one_error_line(err, "out:")


# --------------------------------------------- output folders: one run, nothing lost


def test_a_folder_holding_another_commands_run_is_refused_or_replaced(tmp_path) -> None:
    out = tmp_path / "D"
    code, _, err = run_main(
        ["compare", "--no-jit", "--duration", "1", "--controllers", "passive,skyhook", "--out",
         str(out)]
    )  # fmt: skip
    assert code == 0, err
    before = snapshot(out)
    code, _, err = run_main([*SIM, "--out", str(out)])
    assert code == 2
    assert "--force" in one_error_line(err, "out:")
    assert snapshot(out) == before
    code, _, err = run_main([*SIM, "--out", str(out), "--force"])
    assert code == 0, err
    names = set(snapshot(out)) - {output.MARKER}  # the marker: this tool's folder
    assert names == {"timeseries.parquet", "metrics.json", "manifest.json", "response.png"}
    assert json.loads((out / "manifest.json").read_text())["command"] == "simulate"


def test_a_rerun_of_the_same_command_replaces_its_earlier_run(tmp_path) -> None:
    out = tmp_path / "D"
    base = ["compare", "--no-jit", "--duration", "1", "--out", str(out)]
    assert run_main([*base, "--controllers", "passive,skyhook"])[0] == 0
    assert (out / "skyhook" / "timeseries.parquet").is_file()
    assert run_main([*base, "--controllers", "passive"])[0] == 0
    assert not (out / "skyhook").exists()  # the earlier run's series do not linger
    assert (out / "passive" / "timeseries.parquet").is_file()


def test_dangling_symlink_as_out_is_refused_before_the_run(tmp_path) -> None:
    link = tmp_path / "out"
    link.symlink_to(tmp_path / "missing" / "folder")
    code, _, err = run_main([*SIM, "--out", str(link)])
    assert code == 2
    assert "does not exist" in one_error_line(err, "out:")


def test_staging_happens_inside_an_existing_target(tmp_path, monkeypatch) -> None:
    """Principle 2: an existing --out (a mount point, a link to another disk) is staged
    inside itself, so the final renames never cross a file system."""
    out = tmp_path / "D"
    out.mkdir()
    seen = []
    real = os.replace

    def spy(src, dst):
        seen.append((Path(src), Path(dst)))
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", spy)
    assert run_main([*SIM, "--out", str(out)])[0] == 0
    moves = [(s, d) for s, d in seen if d.parent == out and d.name == "metrics.json"]
    assert moves and all(s.is_relative_to(out) for s, _ in moves), seen


def test_cross_device_rename_falls_back_to_copy(tmp_path, monkeypatch) -> None:
    """os.replace raising EXDEV (a Docker volume) copies within the target instead."""
    real = os.replace

    def exdev(src, dst):  # the staging folder is on "another device" than the target
        if ".staging-" in str(src) and ".staging-" not in str(dst):
            raise OSError(errno.EXDEV, "Invalid cross-device link", str(src), None, str(dst))
        return real(src, dst)

    monkeypatch.setattr(output.os, "replace", exdev)
    out = tmp_path / "D"
    out.mkdir()
    code, _, err = run_main([*SIM, "--out", str(out)])
    assert code == 0, err
    assert {"metrics.json", "manifest.json", "timeseries.parquet"} <= set(snapshot(out))
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != output.MARKER]


@pytest.mark.parametrize("where", ["simulate", "report"])
def test_full_disk_is_one_line_and_leaves_nothing(tmp_path, monkeypatch, where) -> None:
    src = tmp_path / "D"
    if where == "report":
        compare = ["compare", "--no-jit", "--duration", "1", "--controllers", "passive"]
        assert run_main([*compare, "--out", str(src / "compare")])[0] == 0
    before = snapshot(tmp_path)
    real = Path.write_bytes

    def full(self, data):
        real(self, data[: len(data) // 2])  # half written, then the disk is full
        raise OSError(errno.ENOSPC, "No space left on device", str(self))

    monkeypatch.setattr(Path, "write_bytes", full)
    argv = (
        ["report", "--from", str(src), "--no-pdf"]
        if where == "report"
        else [*SIM, "--out", str(src)]
    )
    code, _, err = run_main(argv)
    assert code == 1, err
    line = err.strip().splitlines()
    assert len(line) == 1 and "No space left on device" in line[0], err
    monkeypatch.undo()
    assert snapshot(tmp_path) == before  # no partial file, no hidden temporary file


def test_leftovers_of_killed_runs_are_cleaned_by_the_next_run(tmp_path) -> None:
    out = tmp_path / "D"
    dead = 2**22 + 12345  # above the default pid_max of 4194304: never a live process
    beside = tmp_path / f".D.staging-{dead}-0123abcd"
    beside.mkdir()
    (beside / "metrics.json").write_text("{}")
    legacy = tmp_path / ".D.staging-89abcdef"  # an older version's name, an hour old
    legacy.mkdir()
    os.utime(legacy, (time.time() - 3600, time.time() - 3600))
    live = tmp_path / f".D.staging-{os.getppid()}-fedcba98"  # a run going on meanwhile
    live.mkdir()
    code, _, err = run_main([*SIM, "--out", str(out)])
    assert code == 0, err
    assert not beside.exists() and not legacy.exists()
    assert live.exists()
    assert err.count("left by an interrupted run") == 2
    tmp = out / f".metrics.json.{dead}-00aa00aa.tmp"
    tmp.write_text("partial")
    assert run_main([*SIM, "--out", str(out)])[0] == 0
    assert not tmp.exists()


# ------------------------------------------------------------------- gains.toml merging

META = {"params": "paper", "dt": 0.001}


def test_gains_merge_keeps_every_section_it_does_not_replace() -> None:
    ident = gainsfile.identity("paper", {"m_s": 290.0}, 0.001)
    existing = {
        "meta": {**META, "params_values": {"m_s": 290.0}},
        "af": {"gains": {"K_e": 1.0}},
        "lqr": {"gains": {"rho": 2.0}},
    }
    doc, kept, dropped = gainsfile.merge(
        existing, {"skyhook": {"gains": {"c_sky": 3.0}}}, {**META}, ident, force=False
    )
    assert set(gainsfile.sections(doc)) == {"af", "lqr", "skyhook"}
    assert kept == ["af", "lqr"] and dropped == []
    assert doc["af"] == existing["af"]


def test_gains_of_another_parameter_set_are_refused_before_tuning(tmp_path) -> None:
    """The issue's case: [skyhook] and [af] of another set, then optimize skyhook with
    --params other.toml: the af gains were silently dropped."""
    out = tmp_path / "D"
    out.mkdir()
    text = '[meta]\nparams = "paper"\ndt = 0.001\n\n[af.gains]\nK_e = 1.0\n\n[skyhook.gains]\n'
    text += "c_sky = 2000.0\n"
    (out / "gains.toml").write_text(text)
    as_earlier_run(out, "optimize")
    other = tmp_path / "other.toml"
    other.write_text("m_s = 300.0\n")
    t0 = time.monotonic()
    code, _, err = run_main(
        ["optimize", "--controller", "skyhook", "--params", str(other), "--out", str(out)]
    )
    assert code == 2
    msg = one_error_line(err, "out:")
    assert "'paper'" in msg and "'other'" in msg and "--force" in msg
    assert (out / "gains.toml").read_text() == text
    assert time.monotonic() - t0 < 60  # refused before the NLP is built


def test_merge_under_the_lock_loses_no_section(tmp_path) -> None:
    """Two processes merge into one gains.toml at the same time; both sections survive."""
    script = """
import sys, time, tomli_w
from pathlib import Path
from suspension_study.study.infra import gainsfile
folder, name = Path(sys.argv[1]), sys.argv[2]
ident = gainsfile.identity("paper", {}, 0.001)
with gainsfile.FolderLock(folder.parent) as lock:
    lock.acquire()
    doc = gainsfile.read_gains_doc(folder / "gains.toml")
    time.sleep(0.5)  # both would read the same old file without the lock
    new, _, _ = gainsfile.merge(doc, {name: {"gains": {"g": 1.0}}}, {"params": "paper",
        "dt": 0.001}, ident, False)
    (folder / "gains.toml").write_bytes(tomli_w.dumps(new).encode())
"""
    folder = tmp_path / "D"
    folder.mkdir()
    procs = [
        subprocess.Popen([sys.executable, "-c", script, str(folder), name])
        for name in ("af", "lqr")
    ]
    assert all(p.wait(timeout=120) == 0 for p in procs)
    doc = gainsfile.read_gains_doc(folder / "gains.toml")
    assert set(gainsfile.sections(doc)) == {"af", "lqr"}


def test_failed_optimize_leaves_the_folders_files_untouched(tmp_path) -> None:
    """A failed run used to replace result.json, history.csv, manifest.json and
    convergence.png, so the report listed the failed gains as written. Its record now goes
    to failed/; every earlier file stays byte-identical."""
    out = tmp_path / "D"
    out.mkdir()
    earlier = {
        "gains.toml": '[meta]\nparams = "paper"\ndt = 0.001\n\n[skyhook.gains]\nc_sky = 2.0\n',
        "result.json": '{"controllers": {"skyhook": {"success": true}}}\n',
        "history.csv": "controller,start,iter,objective,inf_pr,inf_du,wall_s\n",
        "manifest.json": '{"command": "optimize"}\n',
        "convergence.png": "png",
    }
    for name, text in earlier.items():
        (out / name).write_text(text)
    as_earlier_run(out, "optimize")
    before = {k: v for k, v in snapshot(out).items() if k != output.MARKER}
    code, stdout, err = run_main(
        ["optimize", "--controller", "skyhook", "--tune", "c_sky", "--travel", "1e-6",
         "--max-iter", "2", "--duration", "0.6", "--no-jit", "--quiet", "--nominal-margins",
         "--out", str(out)]
    )  # fmt: skip
    assert code == 1, err
    now = {k: v for k, v in snapshot(out).items() if k != output.MARKER}
    assert {k: v for k, v in now.items() if not k.startswith("failed/")} == before
    assert {"failed/result.json", "failed/manifest.json", "failed/history.csv"} <= set(now)
    result = json.loads(now["failed/result.json"])
    assert result["controllers"]["skyhook"]["success"] is False
    assert "failed/" in stdout


def test_gainsfile_refuses_a_damaged_file(tmp_path) -> None:
    (tmp_path / "gains.toml").write_bytes(b"\xff\xfe binary")
    with pytest.raises(UserError, match=r"gains\.toml"):
        gainsfile.read_gains_doc(tmp_path / "gains.toml")


def test_study_run_puts_back_step_folders_a_killed_run_moved_aside(tmp_path) -> None:
    from suspension_study.study.pipeline import recover_previous

    (tmp_path / ".optimize.previous-0123abcd").mkdir()
    (tmp_path / ".optimize.previous-0123abcd" / "gains.toml").write_text("x")
    (tmp_path / "linear").mkdir()
    (tmp_path / ".linear.previous-89abcdef").mkdir()
    notes = recover_previous(tmp_path)
    assert (tmp_path / "optimize" / "gains.toml").read_text() == "x"
    assert any("restored" in n for n in notes)
    assert any(".linear.previous-89abcdef" in n for n in notes)
    assert (tmp_path / ".linear.previous-89abcdef").exists()  # reported, never removed


def test_full_disk_during_montecarlo_is_one_line_and_resumable(tmp_path, monkeypatch) -> None:
    """ENOSPC while a chunk is written: one line (exit 1), no partial chunk or temporary
    file; the stored run (run.json) stays for --resume."""
    import pandas as pd

    real = pd.DataFrame.to_parquet

    def full(self, path, *a, **k):
        Path(path).write_bytes(b"PAR1 half")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full)
    out = tmp_path / "mc"
    args = ["montecarlo", "--n", "4", "--workers", "1", "--controllers", "passive",
            "--scenarios", "step", "--duration", "1", "--no-jit", "--no-progress"]  # fmt: skip
    code, _, err = run_main([*args, "--out", str(out)])
    assert code == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0], err
    chunks = out / "chunks"
    assert not (chunks.exists() and list(chunks.iterdir())), list(chunks.iterdir())
    assert (out / "run.json").is_file()
    monkeypatch.setattr(pd.DataFrame, "to_parquet", real)
    code, _, err = run_main([*args, "--out", str(out), "--resume"])
    assert code == 0, err
    assert (out / "samples.parquet").is_file()
