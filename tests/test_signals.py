"""Ctrl-C and SIGTERM obeyed (issue 17): real processes, real signals.

Every case: exit 130 (SIGINT) or 143 (SIGTERM), one line on stderr and no traceback,
nothing new in the output folder's parent (no output folder, no staging leftover). The
signal is sent when the process has reached the stage under test, which each test detects
from the outside (the handlers in /proc, the staging folder, an Ipopt iteration line), so
that the tests do not depend on how fast the machine is.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def start(argv: list[str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-u", "-m", "suspension_study", *argv],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_until(cond, timeout: float = 240.0, what: str = "") -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def catches_sigterm(pid: int) -> bool:
    """Whether the process has installed its SIGTERM handler (the ``study`` entry point
    does so before the slow imports; Python itself never catches SIGTERM)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = next(int(ln.split()[1], 16) for ln in status.splitlines() if ln.startswith("SigCgt"))
    return bool(mask & (1 << (signal.SIGTERM - 1)))


def finish(proc: subprocess.Popen, timeout: float = 30.0) -> tuple[int, str, str, float]:
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err, time.monotonic() - t0


def assert_one_line(err: str, signame: str) -> None:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln and "CasADi" not in ln]
    assert lines and lines[-1].endswith("nothing new written"), err
    assert f"({signame})" in lines[-1], err
    # the interrupt line is the only line of the study's own after the signal
    assert sum("interrupted" in ln for ln in lines) == 1, err


pytestmark = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_during_start_up_is_one_line(tmp_path, sig, code) -> None:
    """Ctrl-C while CasADi, pandas and matplotlib load used to print a 19-line traceback."""
    proc = start(["simulate", "--duration", "1", "--out", str(tmp_path / "o")])
    wait_until(lambda: catches_sigterm(proc.pid), 60, "the signal handlers")
    proc.send_signal(sig)
    rc, _, err, _ = finish(proc)
    assert rc == code, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("sig", "code"),
    [(signal.SIGTERM, 143), pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)],
)
def test_signal_during_a_run_removes_the_staging_folder(tmp_path, sig, code) -> None:
    """SIGTERM (timeout, docker stop) used to leave .NAME.staging-XXXX behind."""
    proc = start(
        ["compare", "--duration", "20", "--road", "iso8608", "--no-jit", "--out",
         str(tmp_path / "o")]
    )  # fmt: skip
    wait_until(lambda: any(".staging-" in p.name for p in tmp_path.iterdir()), 120, "staging")
    proc.send_signal(sig)
    rc, _, err, dt = finish(proc)
    assert rc == code, err
    assert_one_line(err, signal.Signals(sig).name)
    assert not list(tmp_path.iterdir()), list(tmp_path.iterdir())
    assert dt < 10, dt  # "within about a second"; generous for a loaded machine


def test_ctrl_c_during_ipopt_stops_controller_all(tmp_path) -> None:
    """CasADi swallowed the interrupt: --controller all went on for 11-14 s, tuned all four
    controllers, wrote gains.toml and exited 1. Now the first controller's Ipopt is stopped
    through its iteration callback and nothing is written."""
    out = tmp_path / "o"
    proc = start(
        [
            "optimize",
            "--controller",
            "all",
            "--duration",
            "0.6",
            "--nominal-margins",
            "--out",
            str(out),
        ]
    )
    lines: list[str] = []
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        if " iter   1 " in line:
            break
    proc.send_signal(signal.SIGINT)
    rc, rest, err, dt = finish(proc, timeout=60)
    assert rc == 130, err
    assert_one_line(err, "SIGINT")
    tuned = {ln.split()[1] for ln in [*lines, *rest.splitlines()] if ln.startswith("== ")}
    # the controllers in flight (one per worker, two by default) were stopped, the next
    # ones were not started
    assert 1 <= len(tuned) <= 2, tuned
    assert "summary" not in rest
    assert not list(tmp_path.iterdir())
    assert dt < 10, dt


@pytest.mark.slow
def test_staging_of_a_killed_run_is_cleaned_by_the_next_run(tmp_path) -> None:
    """SIGKILL cannot be handled: the next run into the same --out removes its staging."""
    out = tmp_path / "o"
    proc = start(["simulate", "--duration", "20", "--road", "iso8608", "--no-jit", "--out",
                  str(out)])  # fmt: skip
    wait_until(lambda: any(".staging-" in p.name for p in tmp_path.iterdir()), 120, "staging")
    proc.kill()
    proc.wait(timeout=30)
    (leftover,) = [p for p in tmp_path.iterdir() if ".staging-" in p.name]
    rerun = subprocess.run(
        [sys.executable, "-m", "suspension_study", "simulate", "--duration", "1", "--no-jit",
         "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr
    assert f"removed {leftover}" in rerun.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_while_the_report_draws_ends_its_workers(tmp_path, sig, code) -> None:
    """The report forks a PDF process and two figure workers; a signal while they run
    stops all of them and writes no report (the workers ignore Ctrl-C and are ended by
    the parent, so none is left behind drawing)."""
    src = tmp_path / "s"
    done = subprocess.run(
        [sys.executable, "-m", "suspension_study", "compare", "--duration", "2", "--no-jit",
         "--out", str(src / "compare")],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    before = sorted(p.name for p in src.iterdir())
    proc = start(["report", "--from", str(src)])
    # the PDF process at once, then the two figure workers
    wait_until(lambda: len(_children(proc.pid)) >= 3, 120, "the figure workers")
    kids = _children(proc.pid)
    proc.send_signal(sig)
    rc, _, err, dt = finish(proc)
    assert rc == code, err
    assert_one_line(err, signal.Signals(sig).name)
    assert sorted(p.name for p in src.iterdir()) == before  # no report folder
    wait_until(lambda: not any(Path(f"/proc/{k}").exists() for k in kids), 10, "workers gone")
    assert dt < 10, dt


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_ends_when_its_parent_dies(tmp_path) -> None:
    """end_with_parent (the report's workers): killing the parent, as a signal arriving
    mid-fork used to leave it, ends the child instead of orphaning it."""
    code = (
        "import os, time, multiprocessing as mp\n"
        "from suspension_study.study.infra.forking import end_with_parent\n"
        "def child():\n"
        "    end_with_parent()\n"
        "    os.close(1); os.close(2)  # not holding the test's pipes\n"
        "    time.sleep(60)\n"
        "p = mp.get_context('fork').Process(target=child)\n"
        "p.start()\n"
        "print(p.pid, flush=True)\n"
        "time.sleep(1.0)\n"
        "os._exit(0)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    pid = int(out.stdout.split()[0])

    def gone() -> bool:
        try:
            return Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0] == "Z"
        except (OSError, IndexError):
            return True

    wait_until(gone, 10, "the orphaned child to end")


def test_an_error_after_a_swallowed_signal_is_reported_as_the_signal(capsys) -> None:
    """A signal that CasADi swallowed can break the computation after it: a SIGTERM during
    ``compare`` once ended in numpy's LinAlgError on an empty result (a traceback, exit 1).
    With a signal received, any error of the command is reported as that signal: one line,
    its exit code."""
    import argparse

    import numpy as np

    from suspension_study.study.cli import root
    from suspension_study.study.infra import signals as sig_state

    def broken(args):
        raise np.linalg.LinAlgError("0-dimensional array given")

    args = argparse.Namespace(func=broken, command="compare")
    sig_state.reset()
    with pytest.raises(np.linalg.LinAlgError):  # no signal: the error is the error
        root._dispatch(args, ["compare"])
    sig_state._received.append(signal.SIGTERM)
    try:
        with pytest.raises(sig_state.Interrupted) as info:
            root._dispatch(args, ["compare"])
        assert sig_state.exit_code(info.value) == 143
    finally:
        sig_state.reset()
