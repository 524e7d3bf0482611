"""Nothing a user has is deleted, no value silently dropped, every wait bounded (issue 29).

One section per principle of the issue; each test is a case the issue found getting through
on the commands added since issue 17:

1. a folder the tool did not make is never emptied (one check of every command's --out);
2. every requested value appears in the output, with its status;
3. inputs are checked against the run they belong to (and by memory);
4. every wait on a Dask scheduler has a bound, and a signal stops it within about a second;
5. damage is named and repairable (study run, Monte Carlo chunks, the report);
6. the API's registries refuse entries that cannot work, and stay unchanged;
7. a result at a search bound says what it cannot say.

Most cases run the command line in-process (``cli.main``; stderr captured); those about
signals and timing run real processes. A refusal is: exit 2, one line naming the option,
no traceback, nothing written.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import suspension_study as ss
from suspension_study.models import registry
from suspension_study.models.controllers import ControllerError
from suspension_study.models.roads import ROADS, RoadError, register_road
from suspension_study.optimizers.costs import COSTS, register_cost
from suspension_study.optimizers.identify import (
    MAX_RECORD_SAMPLES,
    IdentifyError,
    IdentifyProblem,
    Record,
    interval_within,
)
from suspension_study.study import cli
from suspension_study.study.errors import UserError
from suspension_study.study.infra import output
from suspension_study.study.scenarios import SCENARIOS, register_scenario
from suspension_study.study.sweep import SweepSpec

ROOT = Path(__file__).resolve().parents[1]


def run_main(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:  # argparse refusals
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def one_line(err: str, starts: str) -> str:
    """The single stderr line of a refusal, which must start with ``starts``."""
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    msg = lines[0].split(": error: ", 1)[-1]
    assert msg.startswith(starts), lines[0]
    return msg


def files(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (the tool's marker left out) with its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.name != output.MARKER
    }


def users_folder(path: Path, n: int = 7) -> dict[str, bytes]:
    """A folder of the user's own source files (the issue's case: 7 .py files)."""
    path.mkdir(parents=True)
    for k in range(n):
        (path / f"module_{k}.py").write_text(f"VALUE = {k}\n")
    return files(path)


SIM = ["simulate", "--no-jit", "--duration", "0.5"]


# ============================================================ 1. folders the tool did not make


def test_a_folder_of_the_users_files_is_never_emptied(tmp_path) -> None:
    """The issue: simulate into a folder of .py files wrote among them, and the same command
    again deleted all 7 (exit 0). Now: refused; with --force written beside them; a second
    run, and another command's --force run, remove only what the tool wrote."""
    src = tmp_path / "src"
    mine = users_folder(src)
    code, _, err = run_main([*SIM, "--out", str(src)])
    assert code == 2
    msg = one_line(err, "out:")
    assert "not made by this tool" in msg and "module_0.py" in msg and "--force" in msg
    assert files(src) == mine and not (src / output.MARKER).exists()

    code, _, err = run_main([*SIM, "--out", str(src), "--force"])
    assert code == 0, err
    assert "nothing in it is deleted or replaced" in err
    assert {k: v for k, v in files(src).items() if k in mine} == mine
    assert (src / "metrics.json").is_file()

    for argv in ([*SIM, "--out", str(src)], [*SIM, "--controller", "skyhook", "--out", str(src)]):
        code, _, err = run_main(argv)
        assert code == 0, err
        assert {k: v for k, v in files(src).items() if k in mine} == mine

    code, _, err = run_main(
        ["compare", "--no-jit", "--duration", "0.5", "--controllers", "passive",
         "--out", str(src), "--force"]
    )  # fmt: skip
    assert code == 0, err
    assert "removing the 4 files it wrote" in err  # --force names what it removes
    left = files(src)
    assert {k: v for k, v in left.items() if k in mine} == mine  # every user file kept
    assert "timeseries.parquet" not in left  # the simulate run's own files went
    assert "passive/timeseries.parquet" in left


def test_force_never_replaces_a_file_the_tool_did_not_write(tmp_path) -> None:
    """--force into a folder of the user's: a run whose output has the name of one of the
    user's files is refused at commit, and writes nothing."""
    out = tmp_path / "D"
    out.mkdir()
    (out / "metrics.json").write_text('{"mine": 1}\n')
    before = files(out)
    code, _, err = run_main([*SIM, "--out", str(out), "--force"])
    assert code == 2
    msg = err.strip().splitlines()[-1]
    assert "would replace metrics.json" in msg and "nothing was written" in msg, err
    assert files(out) == before


def test_a_marker_naming_files_outside_its_folder_is_refused(tmp_path) -> None:
    """A marker is input too: one naming '../victim.txt' must not make a run delete it."""
    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    out = tmp_path / "D"
    assert run_main([*SIM, "--out", str(out)])[0] == 0
    marker = json.loads((out / output.MARKER).read_text())
    marker["files"].append("../victim.txt")
    (out / output.MARKER).write_text(json.dumps(marker))
    for force in ([], ["--force"]):
        code, _, err = run_main(
            ["compare", "--no-jit", "--duration", "0.5", "--out", str(out), *force]
        )
        assert code == 2
        assert "is damaged" in one_line(err, "out:")
    assert victim.read_text() == "mine\n"


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("", "an empty path"),
        (".", "is the current folder"),
        ("..", "holds the current folder"),
        ("{root}/models/out", "inside the project's source folder"),
        ("{root}/tests/out", "inside the project's source folder"),
    ],
)
def test_empty_current_and_source_folders_are_refused(tmp_path, monkeypatch, text, why) -> None:
    """``--out ''`` wrote into the current folder (and a second run deleted its files)."""
    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.chdir(here)
    target = Path(text.format(root=ROOT)) if "{root}" in text else None
    assert target is None or not target.exists()
    try:
        code, _, err = run_main([*SIM, "--out", str(target) if target else text])
        assert code == 2
        assert why in one_line(err, "out:")
        assert not list(here.iterdir())
        assert target is None or not target.exists()
    finally:  # a version that writes there must not leave it in the source tree
        if target is not None and target.exists():
            shutil.rmtree(target)


def test_the_source_tree_itself_is_refused(tmp_path, monkeypatch) -> None:
    """The tree's top folder (a stand-in here: a version without the check would write
    into the real one, and a second run of it empty it)."""
    tree = tmp_path / "checkout"
    (tree / "models").mkdir(parents=True)
    monkeypatch.setattr(output, "source_folders", lambda: ((tree / "models",), (tree,)))
    code, _, err = run_main([*SIM, "--out", str(tree)])
    assert code == 2
    assert "is the project's source tree" in one_line(err, "out:")
    assert sorted(p.name for p in tree.iterdir()) == ["models"]


#: Every command that writes a folder, with arguments that would run (the --out check comes
#: first, so none of them gets to its work).
COMMANDS = {
    "simulate": SIM,
    "compare": ["compare", "--no-jit", "--duration", "0.5"],
    "force-tracking": ["force-tracking", "--no-jit"],
    "optimize": ["optimize", "--controller", "skyhook", "--no-jit", "--max-iter", "1"],
    "linear": ["linear", "--controller", "skyhook", "--no-jit"],
    "montecarlo": ["montecarlo", "--n", "2", "--no-jit"],
    "sweep": ["sweep", "--param", "m_s", "--values", "290", "--no-jit"],
    "identify": ["identify", "--data", "record.csv", "--fit", "alpha", "--no-jit"],
    "export": ["export", "--controller", "skyhook", "--no-compile", "--no-jit"],
    "run": ["run", "--quick"],
    "report": ["report", "--from", "{tmp}", "--no-pdf"],
    "tradeoff": ["tradeoff", "--controllers", "skyhook", "--points", "2", "--no-jit"],
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_checks_its_folder_the_same_way(tmp_path, command) -> None:
    """identify and sweep never checked their --out (they mixed runs and replaced a
    simulate run's manifest). Every command now refuses a folder of the user's with the
    same words (one function), before any work."""
    src = tmp_path / "src"
    mine = users_folder(src, 2)
    argv = [a.format(tmp=tmp_path) for a in COMMANDS[command]]
    t0 = time.monotonic()
    code, _, err = run_main([*argv, "--out", str(src)])
    assert code == 2, err
    assert one_line(err, "out:") == (
        f"out: {src} is not empty and was not made by this tool (it holds module_0.py, "
        "module_1.py); choose a new or empty folder, or add --force to write into it "
        "(nothing in it is then deleted or replaced)"
    )
    assert files(src) == mine
    assert time.monotonic() - t0 < 60  # before the work (generous: loaded machine)


@pytest.mark.parametrize("command", ["sweep", "identify", "montecarlo", "report"])
def test_a_simulate_folder_is_not_mixed_with_another_run(tmp_path, command) -> None:
    out = tmp_path / "sim"
    assert run_main([*SIM, "--out", str(out)])[0] == 0
    before = files(out)
    argv = [a.format(tmp=tmp_path) for a in COMMANDS[command]]
    code, _, err = run_main([*argv, "--out", str(out)])
    assert code == 2
    assert "holds a 'study simulate' run" in one_line(err, "out:")
    assert files(out) == before


def test_results_never_replaces_a_file_it_did_not_write(tmp_path) -> None:
    mine = tmp_path / "notes.md"
    mine.write_text("# my notes\n")
    code, _, err = run_main(["results", "--from", str(tmp_path), "--out", str(mine)])
    assert code == 2
    assert "was not written by this tool" in one_line(err, "out:")
    assert mine.read_text() == "# my notes\n"


def test_merged_gains_keep_a_record_of_every_section(tmp_path) -> None:
    """Two optimize runs merge lqr and skyhook into one gains.toml; result.json describes
    the last run only, so sections.json records each section's run and result."""
    out = tmp_path / "opt"
    base = ["optimize", "--max-iter", "3", "--duration", "0.6", "--no-jit", "--quiet"]
    for name in ("lqr", "skyhook"):
        code, _, err = run_main([*base, "--controller", name, "--out", str(out)])
        assert code == 0, err
    import tomllib

    gains = tomllib.loads((out / "gains.toml").read_text())
    records = json.loads((out / "sections.json").read_text())
    assert set(records) == {k for k in gains if k != "meta"} == {"lqr", "skyhook"}
    for name in ("lqr", "skyhook"):
        run = records[name]["run"]
        assert f"--controller {name}" in run["command"]
        assert run["params"] == "paper" and run["duration_s"] == 0.6
        assert records[name]["result"]["cost_final"] == gains[name]["cost_final"]
    assert list(json.loads((out / "result.json").read_text())["controllers"]) == ["skyhook"]


def test_montecarlo_force_keeps_the_users_files(tmp_path) -> None:
    """--force used to empty the whole folder (every non-hidden file) before the run."""
    out = tmp_path / "mc"
    assert run_main([*SIM, "--out", str(out)])[0] == 0
    (out / "notes.txt").write_text("mine\n")
    code, _, err = run_main(
        ["montecarlo", "--n", "2", "--controllers", "passive", "--scenarios", "step",
         "--workers", "1", "--no-jit", "--duration", "0.5", "--no-progress", "--force",
         "--out", str(out)]
    )  # fmt: skip
    assert code == 0, err
    assert (out / "notes.txt").read_text() == "mine\n"
    assert not (out / "timeseries.parquet").exists() and (out / "samples.parquet").is_file()


# ============================================================ 2. every requested value


def test_every_requested_value_appears_with_its_status(tmp_path) -> None:
    """m_s = 0.01 was refused for every controller and simply missing from sweep.csv
    (exit 0, nothing on stderr)."""
    out = tmp_path / "sw"
    code, _, err = run_main(
        ["sweep", "--param", "m_s", "--values", "290,0.01", "--controllers", "skyhook",
         "--duration", "0.5", "--no-jit", "--out", str(out)]
    )  # fmt: skip
    assert code == 0, err
    df = pd.read_csv(out / "sweep.csv")
    assert sorted(set(df["value"])) == [0.01, 290.0]
    bad = df[df["value"] == 0.01]
    assert set(bad["status"]) == {"refused"} and bad["result"].isna().all()
    assert set(bad["controller"]) == {"passive", "skyhook"}
    assert set(bad["metric"]) == set(df[df["value"] == 290]["metric"])  # a row per metric
    assert bad["detail"].str.len().min() > 10  # why, in one line
    assert (df[df["value"] == 290]["status"] == "ok").all()
    warnings = [ln for ln in err.splitlines() if ln.startswith("study sweep: warning: m_s = 0.01")]
    assert warnings, err


def test_repeated_values_are_refused(tmp_path) -> None:
    """--values 290,290 wrote every row twice."""
    code, _, err = run_main(
        ["sweep", "--param", "m_s", "--values", "290,290", "--out", str(tmp_path / "sw")]
    )
    assert code == 2
    assert "290 given more than once" in one_line(err, "values:")
    assert not (tmp_path / "sw").exists()
    with pytest.raises(UserError, match=r"^values: 250 given more than once"):
        SweepSpec("m_s", (250.0, 300.0, 250.0), ("lqr",))


def test_a_sweep_every_run_refuses_names_the_reason(tmp_path) -> None:
    """At --dt 1 every run is refused (RK4 unstable); the message said "unknown metric
    'rms_body_acc'"."""
    code, _, err = run_main(
        ["sweep", "--param", "m_s", "--values", "290", "--dt", "1", "--no-jit",
         "--out", str(tmp_path / "sw")]
    )  # fmt: skip
    assert code == 2
    msg = one_line(err, "substeps:")
    assert "per 1 s are unstable" in msg and "every run of the sweep was refused" in msg
    assert "unknown metric" not in msg and not (tmp_path / "sw").exists()


# ============================================================ 3. inputs checked against the run


def _sensors(tmp_path: Path, delay: int) -> str:
    f = tmp_path / f"delay{delay}.toml"
    f.write_text(f"[body_acc]\ndelay = {delay}\n")
    return str(f)


def test_a_sensor_delay_longer_than_the_run_is_refused(tmp_path) -> None:
    """1000 periods of delay in a 500-period run: the controller never saw the signal."""
    sensors = _sensors(tmp_path, 600)
    for argv in (
        [*SIM, "--controller", "skyhook"],
        ["montecarlo", "--n", "2", "--no-jit", "--duration", "0.5", "--no-progress"],
    ):
        code, _, err = run_main([*argv, "--sensors", sensors, "--out", str(tmp_path / "o")])
        assert code == 2, err
        msg = one_line(err, "sensors.body_acc.delay:")
        assert "600 control periods (0.6 s)" in msg and "500 periods, 0.5 s" in msg
        assert not (tmp_path / "o").exists()  # Monte Carlo used to write run.json first


def test_a_sensor_delay_beyond_memory_is_refused_at_once(tmp_path) -> None:
    """A delay of 1e9 periods built 1e9 states (MemoryError, or ran on)."""
    from suspension_study.models.sensors import MAX_DELAY

    t0 = time.monotonic()
    code, _, err = run_main([*SIM, "--sensors", _sensors(tmp_path, 10**9), "--out", "o"])
    assert code == 2
    assert f"at most {MAX_DELAY} control periods" in one_line(err, "sensors.body_acc.delay:")
    assert time.monotonic() - t0 < 30


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_identify_record_length_is_bounded(tmp_path, suffix) -> None:
    """A 2e6-row record ended after a minute in std::bad_alloc; one more sample than the
    documented maximum is refused before the record is read whole."""
    n = MAX_RECORD_SAMPLES + 1
    t = np.arange(n) * 1e-3
    df = pd.DataFrame({"t": t, "zr": 0.01 * np.sin(t), "i_v": 0.01 * np.cos(t), "p_L": t})
    data = tmp_path / f"record{suffix}"
    df.to_parquet(data) if suffix == ".parquet" else df.to_csv(data, index=False)
    code, _, err = run_main(
        ["identify", "--data", str(data), "--fit", "alpha", "--out", str(tmp_path / "o")]
    )
    assert code == 2
    assert f"identify fits at most {MAX_RECORD_SAMPLES}" in one_line(err, "data:")
    assert not (tmp_path / "o").exists()
    rec = Record(t, df["zr"].to_numpy(), df["i_v"].to_numpy(), {"p_L": df["p_L"].to_numpy()})
    with pytest.raises(IdentifyError, match=r"^data: the record has 100001 samples"):
        IdentifyProblem(rec, ("alpha",), ss.settings("paper").params, ("p_L",)).check()


def test_identify_documents_its_maximum_record_length() -> None:
    text = (ROOT / "docs" / "IDENTIFY.md").read_text()
    assert f"{MAX_RECORD_SAMPLES:,}".replace(",", " ") in text


# ============================================================ 4. every wait bounded


class FakeServer:
    """A TCP server that accepts connections and then never answers (``silent``) or answers
    with something that is not a Dask handshake (``ssh``)."""

    def __init__(self, mode: str):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.address = f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"
        self.mode = mode
        self.accepted = threading.Event()
        self.conns: list[socket.socket] = []
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            if self.mode == "ssh":
                conn.sendall(b"SSH-2.0-OpenSSH_9.6\r\n")
            self.accepted.set()

    def close(self) -> None:
        for c in [*self.conns, self.sock]:
            c.close()


@pytest.fixture
def fake_server(request):
    server = FakeServer(request.param)
    yield server
    server.close()


MC = ["montecarlo", "--n", "2", "--controllers", "passive", "--scenarios", "step", "--no-jit",
      "--duration", "0.5", "--no-progress"]  # fmt: skip


@pytest.mark.parametrize(
    ("fake_server", "says"),
    [
        ("silent", "accepted the connection but sent no Dask handshake within 2 s"),
        ("ssh", "is not a Dask scheduler (it answered 'SSH-2.0-'"),
    ],
    indirect=["fake_server"],
)
def test_a_scheduler_that_is_not_dask_is_one_line(tmp_path, fake_server, says) -> None:
    """A server that accepts and never answers kept the run waiting (still running at
    60 s); one that answers garbage gave a numpy traceback ('Unable to allocate 3.07 EiB')."""
    t0 = time.monotonic()
    code, _, err = run_main(
        [*MC, "--scheduler", fake_server.address, "--scheduler-timeout", "2", "--out",
         str(tmp_path / "o")]
    )  # fmt: skip
    wall = time.monotonic() - t0
    assert code == 2
    msg = one_line(err, f"scheduler: {fake_server.address}")
    assert says in msg
    assert wall < 30  # bounded by --scheduler-timeout (generous: loaded machine)
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def scheduler_without_workers():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=0, dashboard_address=None, processes=False)
    yield cluster.scheduler_address
    cluster.close()


def test_a_scheduler_without_workers_is_one_line(tmp_path, scheduler_without_workers) -> None:
    """It said 'failed: TimeoutError'."""
    addr = scheduler_without_workers
    code, _, err = run_main(
        [*MC, "--scheduler", addr, "--scheduler-timeout", "1", "--out", str(tmp_path / "o")]
    )
    assert code == 2
    msg = one_line(err, f"scheduler: {addr} has no workers (none joined within 1 s)")
    assert f"dask worker {addr}" in msg
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_waiting_on_a_silent_scheduler_stops_in_a_second(
    tmp_path, sig, code
) -> None:
    """SIGTERM took more than 5 s (the Dask client's 20 s timeout on exit). The signal is
    sent once the process waits on the server (it accepted the connection). Measured on an
    idle 2-core machine: the interrupt line 1-10 ms after the signal, the exit 0.8-1.0 s
    after it (the interpreter's teardown); 2.7 s while another test run loaded both cores,
    hence the bound of 5 s, the time the issue measured as too long."""
    server = FakeServer("silent")
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "suspension_study", *MC, "--scheduler", server.address,
             "--scheduler-timeout", "120", "--out", str(tmp_path / "o")],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        assert server.accepted.wait(120), "the command never connected"
        time.sleep(0.3)  # inside the wait
        t0 = time.monotonic()
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        wall = time.monotonic() - t0
    finally:
        server.close()
    assert proc.returncode == code, err
    assert "Traceback" not in err and err.strip().endswith("nothing new written"), err
    assert wall < 5, wall  # see the docstring
    assert not (tmp_path / "o").exists()


# ============================================================ 5. damage named and repaired


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    """study run --quick with the force-tracking and the three nominal comparisons only."""
    out = tmp_path_factory.mktemp("study") / "s"
    argv = ["run", "--quick", "--no-pdf", "--out", str(out), "--skip", SKIP]
    code, stdout, err = run_main(argv)
    assert code == 0, stdout + err
    return out, argv


SKIP = "optimize,compare-tuned,linear,montecarlo,sensors,tradeoff,report"


def test_a_damaged_step_result_is_run_again(small_study) -> None:
    """A truncated metrics.json was reused ('inputs unchanged'); the report then failed and
    told the user to run the same command again, which failed the same way."""
    out, argv = small_study
    step = out / "compare-nominal-step"
    good = (step / "metrics.json").read_bytes()
    (step / "metrics.json").write_bytes(good[: len(good) // 2])
    code, stdout, err = run_main(argv)
    assert code == 0, stdout + err
    assert "compare-nominal-step: metrics.json cannot be read" in stdout
    assert "running the step again" in stdout
    assert "reuse compare-nominal-sine" in stdout  # the others are reused
    assert json.loads((step / "metrics.json").read_text()) == json.loads(good)

    (step / "lqr" / "timeseries.parquet").unlink()  # a step's time series missing
    code, stdout, _ = run_main(argv)
    assert code == 0 and "lqr/timeseries.parquet is missing: running the step again" in stdout
    assert (step / "lqr" / "timeseries.parquet").is_file()

    code, stdout, _ = run_main([*argv, "--rerun", "force"])  # --rerun STEP: that step only
    assert code == 0
    assert "force: running" in stdout and "reuse compare-nominal-step" in stdout
    code, _, err = run_main([*argv, "--rerun", "nosuchstep"])
    assert code == 2 and "unknown step 'nosuchstep'" in one_line(err, "rerun:")


def test_a_report_with_a_missing_input_says_which(small_study, tmp_path) -> None:
    """One step's time series missing left that controller out of the figures silently."""
    out, _ = small_study
    root = tmp_path / "partial"
    root.mkdir()
    for name in ("force", "compare-nominal-step"):
        shutil.copytree(out / name, root / name)
    (root / "compare-nominal-step" / "skyhook" / "timeseries.parquet").unlink()
    code, stdout, err = run_main(["report", "--from", str(root), "--no-pdf"])
    assert code == 0, err
    line = "skyhook/timeseries.parquet is missing: skyhook is left out of the figures"
    assert any(line in ln and ln.startswith("report: note:") for ln in stdout.splitlines())
    assert line in (root / "report" / "report.html").read_text()


def test_a_damaged_montecarlo_chunk_is_computed_again_on_resume(tmp_path) -> None:
    """A chunk damaged inside its data pages (its footer intact) stopped --resume with a
    clean message; nothing short of deleting the chunk by hand could finish the run."""
    out = tmp_path / "mc"
    argv = ["montecarlo", "--n", "8", "--chunk-size", "4", "--controllers", "passive",
            "--scenarios", "step", "--workers", "1", "--no-jit", "--duration", "0.5",
            "--no-progress", "--out", str(out)]  # fmt: skip
    assert run_main(argv)[0] == 0
    first = pd.read_parquet(out / "samples.parquet")
    chunk = out / "chunks" / "chunk-000001.parquet"
    raw = bytearray(chunk.read_bytes())
    footer = int.from_bytes(raw[-8:-4], "little")  # the metadata's length, before b"PAR1"
    end = len(raw) - 8 - footer
    raw[4:end] = b"\xa5" * (end - 4)  # the data pages, between the magic and the metadata
    chunk.write_bytes(bytes(raw))
    import pyarrow.parquet as pq

    assert pq.ParquetFile(chunk).metadata.num_rows == 4  # the footer still says "complete"
    code, _, err = run_main([*argv, "--resume"])
    assert code == 0, err
    assert "note: chunk 1" in err and "computing it again" in err
    pd.testing.assert_frame_equal(pd.read_parquet(out / "samples.parquet"), first)


# ============================================================ 6. the API refuses at the door


def _factory(params, ts):
    return registry.entry("skyhook").factory(params, ts)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"name": ""}, "name: must be a non-empty string"),
        ({"name": "my/pd"}, "name: 'my/pd' cannot name a controller"),
        ({"name": "-pd"}, "name: '-pd' cannot name a controller"),
        ({"name": "a,b"}, "name: 'a,b' cannot name a controller"),
        ({"name": "my pd"}, "name: 'my pd' cannot name a controller"),
        ({"name": "all"}, "name: 'all' is a reserved word"),
        ({"name": "LQR"}, "name: 'LQR' differs from the registered controller 'lqr' only"),
        ({"name": "lqr"}, "name: controller 'lqr' is already registered"),
        ({"factory": lambda params: None}, "factory: cannot be called as factory(params, ts)"),
        ({"factory": 3}, "factory: must be callable"),
        ({"label": " "}, "label: must be a non-empty string"),
        ({"colour": "not-a-colour"}, "colour: 'not-a-colour' is not a Matplotlib colour"),
        ({"export_stem": "my-pd"}, "export_stem: must be a C identifier"),
        ({"export_stem": "lqr_controller"}, "export_stem: 'lqr_controller' is another"),
        ({"headline_rank": "1"}, "headline_rank: must be an integer"),
        ({"mc_references": ("nope",)}, "mc_references: unknown controller 'nope'"),
    ],
)
def test_a_controller_that_cannot_work_is_refused(kwargs, field) -> None:
    before = dict(registry._REGISTRY)
    args = {"name": "my-pd", "factory": _factory, "label": "PD", "colour": "#8c564b", **kwargs}
    name, factory = args.pop("name"), args.pop("factory")
    with pytest.raises(ControllerError) as info:
        ss.register_controller(name, factory, **args)
    assert str(info.value).startswith(field), str(info.value)
    assert registry._REGISTRY == before  # unchanged: the name is still free
    entry = ss.register_controller("my-pd", _factory, label="PD", colour="tab:brown")
    try:
        assert registry.entry("my-pd") is entry
    finally:
        ss.unregister_controller("my-pd")


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("bad name", lambda t, dt, s: (t, s), {}), "name: 'bad name' cannot name a road"),
        (("STEP", lambda t, dt, s: (t, s), {}), "name: 'STEP' differs from the registered"),
        (("r", lambda t: t, {}), "generate: cannot be called as generate(t, dt, settings)"),
        (("r", lambda t, dt, s: (t, s), [1]), "defaults: must be a table"),
        (("r", lambda t, dt, s: (t, s), {"h": math.nan}), "defaults.h: must be a finite"),
        (("r", lambda t, dt, s: (t, s), {"h": [1]}), "defaults.h: must be a finite"),
        (("r", lambda t, dt, s: (t, s), {"dt": 1.0}), "defaults.dt: reserved"),
        (("r", lambda t, dt, s: (t, s), {"h": 1.0}, "", "event", {"g": "x"}), "settings_help.g"),
    ],
)
def test_a_road_that_cannot_work_is_refused(args, field) -> None:
    before = dict(ROADS)
    with pytest.raises(RoadError) as info:
        register_road(*args)
    assert str(info.value).startswith(field), str(info.value)
    assert ROADS == before


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (("a/b", "step", {}), "name: 'a/b' cannot name a scenario"),
        (("s2", "nope", {}), "road: unknown road 'nope'"),
        (("s2", "step", {"height": "high"}), "settings.height: must be a finite number"),
        (("s2", "step", {"height": math.inf}), "settings.height: must be a finite number"),
        (("s2", "iso8608", {"road_class": 3}), "settings.road_class: must be a string"),
        (("s2", "step", {"nope": 1.0}), "settings.nope: unknown setting"),
    ],
)
def test_a_scenario_that_cannot_work_is_refused(args, field) -> None:
    before = dict(SCENARIOS)
    with pytest.raises(UserError) as info:
        register_scenario(*args)
    assert str(info.value).startswith(field), str(info.value)
    assert SCENARIOS == before


def _raises(acc, dt):
    raise ZeroDivisionError("boom")


@pytest.mark.parametrize(
    ("numeric", "symbolic", "field"),
    [
        (_raises, lambda a, dt: a[0], "numeric: fails on a test record (ZeroDivisionError"),
        (lambda a, dt: math.nan, lambda a, dt: a[0], "numeric: gives nan"),
        (lambda a, dt: 1.0, lambda a, dt: a, "symbolic: fails on a 1 x N MX row"),
        (lambda a, dt: 1.0, lambda a, dt: "x", "symbolic: fails on a 1 x N MX row"),
        (lambda a, dt: float(np.mean(a**2)), lambda a, dt: 2 * a[0], "symbolic: gives"),
    ],
)
def test_a_cost_that_cannot_work_is_refused(numeric, symbolic, field) -> None:
    """The tuning minimises the symbolic form and the report scores the numeric one: a cost
    whose forms fail or disagree could never be used (it still took the name)."""
    before = dict(COSTS)
    with pytest.raises(ValueError) as info:
        register_cost("my-cost", numeric, symbolic)
    assert str(info.value).startswith(field), str(info.value)
    assert COSTS == before


# ============================================================ 7. a result at a bound


def test_interval_within_cuts_at_the_bounds() -> None:
    """Closed form: value * exp(+-1.96 sd), then min/max with the bounds."""
    z = 1.959963984540054
    lo, hi, cut = interval_within(1.0, 0.1, 0.5, 2.0)
    assert (lo, hi, cut) == (
        pytest.approx(math.exp(-z * 0.1)),
        pytest.approx(math.exp(z * 0.1)),
        "",
    )
    assert interval_within(1.0, 0.1, 0.5, 1.1)[1:] == (1.1, "high")
    assert interval_within(1.0, 0.1, 0.9, 2.0)[0::2] == (0.9, "low")
    assert interval_within(1.0, math.inf, 0.5, 2.0) == (0.5, 2.0, "both")


@pytest.fixture(scope="module")
def rig_record(tmp_path_factory):
    """3 s of skyhook on ISO class C with the plant of tests/test_identify.py (tau = 0.7 x
    paper's), 2 % white noise: the record asks for tau = 3.22 ms."""
    from suspension_study.models.catalog import make_loop
    from suspension_study.models.parameters import get_params
    from suspension_study.models.roads import make_road
    from suspension_study.models.simulator import simulate
    from suspension_study.optimizers.identify import FIT_SIGNALS

    paper = get_params("paper")
    truth = paper.with_values(
        name="truth", alpha=paper.alpha * 1.3, tau=paper.tau * 0.7, k_v=paper.k_v * 0.9
    )
    df = simulate(make_loop("skyhook", truth), make_road("iso8608", 3.0, 1e-3), truth).to_pandas()
    rng = np.random.default_rng(1)
    for s in FIT_SIGNALS:
        df[s] = df[s] + 0.02 * np.sqrt(np.mean(df[s] ** 2)) * rng.standard_normal(len(df))
    d = tmp_path_factory.mktemp("rig")
    df.to_parquet(d / "rig.parquet", index=False)
    start = d / "start.toml"  # the rig's values but tau, which starts below the truth
    start.write_text(f"alpha = {truth.alpha!r}\nk_v = {truth.k_v!r}\ntau = 2.5e-3\n")
    return d / "rig.parquet", start, truth


def test_a_fit_at_a_search_bound_never_writes_an_interval_past_it(
    tmp_path, monkeypatch, rig_record
) -> None:
    """The search box of tau ends at the truth (3.22 ms): the fit stops at the bound, and
    params.toml held a 95 % interval reaching past it. Now the value is reported as the
    bound and the interval is cut there, in params.toml, identify.json and the table."""
    from suspension_study.models.parameters import PARAM_BOUNDS
    from suspension_study.study.config import load_params

    data, start, truth = rig_record
    upper = truth.tau
    monkeypatch.setitem(PARAM_BOUNDS, "tau", (1e-3, upper))
    out = tmp_path / "fit"
    code, stdout, err = run_main(
        ["identify", "--data", str(data), "--fit", "tau", "--params", str(start), "--no-jit",
         "--out", str(out)]
    )  # fmt: skip
    assert code == 0, err
    e = json.loads((out / "identify.json").read_text())["parameters"]["tau"]
    assert e["at_bound"] and e["reported_as"] == "bound"
    assert e["ci95_high"] <= upper and e["ci95_truncated"] == "high"
    provenance = load_params(str(out / "params.toml")).provenance["tau"]
    assert "a bound and not an estimate" in provenance
    low, high = (float(v) for v in provenance.split("[")[1].split("]")[0].split(","))
    assert low <= high <= upper * (1 + 1e-6)  # 6 significant digits in the file
    assert "value is the bound" in stdout
    assert "that is the bound, not an estimate" in err
