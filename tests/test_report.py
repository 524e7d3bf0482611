"""``study run`` and ``study report``: a small study rendered to HTML and PDF, and bad input.

One quick study (``study run --quick``: 1 s scenarios, 2 Ipopt iterations, 8 Monte Carlo
samples, no JIT) is built once per module and read by the tests. The HTML must hold every
section and figure with no external resource; the PDF must have text for every section
(pypdf) and render with pdftoppm; headless Chromium must load the HTML with no console
message and draw every figure (screenshot kept in the test's temporary folder).
"""

from __future__ import annotations

import contextlib
import io
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from suspension_study.reports.html import SECTIONS
from suspension_study.study.cli import main
from suspension_study.study.infra.output import MARKER

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)

STEP_FOLDERS = (
    "force",
    "optimize",
    "compare-nominal-step",
    "compare-nominal-sine",
    "compare-nominal-iso8608",
    "compare-tuned-step",
    "compare-tuned-sine",
    "compare-tuned-iso8608",
    "compare-tuned-bump",
    "linear",
)
#: The steps after montecarlo (step 11) and their numbers; the report is step 15.
SENSOR_STEPS = {"sensors-compare": 12, "sensors-linear": 13, "tradeoff": 14}
N_STEPS = 15

#: Caption fragments of the figures every complete quick study must have, with counts.
FIGURES = {
    "Change of the RMS body acceleration": 1,
    "paper Fig. 8": 1,
    "paper Figs 10-11": 6,
    "paper Fig. 9": 3,
    "Ipopt convergence": 1,
    "Bode magnitudes": 1,
    "Closed-loop poles": 1,
    "Loop-gain Bode of the force loop and the outer loop": 1,
    "Sensitivity S = 1/(1 + L)": 1,
    "Nyquist curves of L": 1,
    "plants scattered as in the Monte Carlo": 1,
    "The paper's designs": 0,
    "of AF2 against time on the sine road": 1,
    "Comfort gain over passive (ISO 2631 weighted RMS acceleration a_w) against mean": 1,
}
MC_FIGURES = {
    "Distribution of the RMS body acc.": 1,
    "Empirical CDF of the RMS body acc.": 1,
    "Distribution of the ISO 2631 weighted RMS acc.": 1,
    "Distribution of the peak susp. travel": 1,
    "Distribution of the RMS dyn. tyre load / static": 1,
    "Empirical CDF of the RMS dyn. tyre load / static": 1,
    "Tornado of the sensitivities": 1,
    "most sensitive parameters": 1,
    "Sensitivity of the RMS body acceleration": 1,
    "Convergence of the Monte Carlo": 1,
}


def run_main(argv: list[str]) -> tuple[int, str, str]:
    """Run the CLI in-process; return (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return int(code), out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def study(quick_study) -> dict:
    """A complete quick study with its report (tests/conftest.py: one per session)."""
    return quick_study


def has_montecarlo() -> bool:
    from suspension_study.study.cli import subcommands

    return "montecarlo" in subcommands()


def test_run_writes_every_step_with_progress_and_records(study):
    root, out = study["root"], study["out"]
    record = json.loads((root / "run.json").read_text())
    failed = [s for s in record["steps"] if s["status"] == "failed"]
    assert study["code"] == (1 if failed else 0), out
    assert all(s["name"] == "optimize" for s in failed), failed  # 2 iterations may not converge
    for k, name in [*enumerate(STEP_FOLDERS, start=1), *((v, n) for n, v in SENSOR_STEPS.items())]:
        assert f"[{k}/{N_STEPS}] {name}: running ..." in out
        assert re.search(rf"study run: step {k}/{N_STEPS}, \d+:\d\d elapsed, ETA ", out)
        step = json.loads((root / name / ".step.json").read_text())
        assert re.fullmatch(r"[0-9a-f]{64}", step["hash"])
        assert step["command"].startswith("study ")
        assert step["exit_code"] in (0, 1)
        assert step["wall_s"] > 0
        manifest = json.loads((root / name / "manifest.json").read_text())
        assert manifest["argv"] == step["argv"]  # the step's own command, not 'study run'
    if has_montecarlo():
        assert (root / "montecarlo" / "summary.json").is_file()
    assert f"[{N_STEPS}/{N_STEPS}] report" in out
    assert (root / "report" / "report.html").is_file()
    assert (root / "report" / "report.pdf").is_file()
    # the report's own cache, and the marker of a folder the tool made
    left = [p for p in root.glob(".*") if p.name not in (".report-cache", MARKER)]
    assert not left, "staging or previous folders left behind"


def test_html_has_every_section_and_figure_and_nothing_external(study):
    text = (study["root"] / "report" / "report.html").read_text()
    for sid, num, title in SECTIONS:
        assert f'<section id="{sid}">' in text
        assert re.search(rf'<h2><span class="num">{num}</span> {re.escape(title)}</h2>', text)
    n_fig = text.count("<figure ")
    assert n_fig == text.count("<svg ") == len(re.findall(r"<figcaption><b>Figure \d+\.", text))
    expected = dict(FIGURES, **(MC_FIGURES if has_montecarlo() else {}))
    for caption, count in expected.items():
        assert text.count(caption) >= count, caption
    assert n_fig >= sum(expected.values())
    assert "<script" not in text and "<link" not in text and " src=" not in text
    refs = {h for h in re.findall(r'href="([^"]*)"', text) if not h.startswith("data:image/")}
    assert refs <= {f"#{m}" for m in _ids(text)}  # in-page links and inline images only
    ids = re.findall(r'\bid="([^"]+)"', text)
    assert len(ids) == len(set(ids)), "duplicate ids across the inline SVGs"
    assert "Missing:" not in text or not has_montecarlo()
    # the summary is made of numbers from the files
    metrics = json.loads((study["root"] / "compare-tuned-sine" / "metrics.json").read_text())
    assert f"{metrics['af-afc']['rms_body_acc']:.3g} m/s²" in text


def _ids(text: str) -> list[str]:
    return re.findall(r'\bid="([^"]+)"', text)


def test_implementable_controllers_in_every_comparison_table_with_their_checks(study):
    """The H∞ controller and the LQG are in every table that lists the compared controllers
    (any table naming both skyhook and LQR but the full-state one, which lists the full-state
    controllers with their realisations and the best implementable), the H∞ design table
    gives the gamma and discretisation checks of margins.json (within the issue's 2 % and
    1 %), the tuned hinf is stable with both disk margins >= 0.3 on >= 99 % of the Monte
    Carlo's 500 plants, and the summary says whether an implementable controller is as good
    as a full-state one."""
    import html as html_lib

    text = (study["root"] / "report" / "report.html").read_text()
    tables = [
        html_lib.unescape(re.sub(r"<[^>]+>", " ", t))
        for t in re.findall(r"<table.*?</table>", text, flags=re.S)
    ]
    listing = [
        t
        for t in tables
        if "skyhook" in t and "LQR" in t and "How much of each full-state" not in t
    ]
    assert len(listing) >= 10
    for t in listing:
        assert "H∞" in t and "LQG" in t, t[:200]
    margins = json.loads((study["root"] / "linear" / "margins.json").read_text())
    design = margins["hinf"]["design"]
    # stable with both disk margins >= 0.3 on >= 99 % of the Monte Carlo's 500 plants (the
    # issue's bound for the H∞ controller; the LQG's count is reported, not bounded)
    sc = design["scatter"]
    assert sc["n"] == 500 and sc["disk_margin_ok"] >= 0.99 * sc["n"], sc
    assert margins["lqg"]["design"]["scatter"]["n"] == 500
    assert abs(design["gamma_check"]) <= 0.02 and design["response_error_fit"] <= 0.01
    hinf_table = next(t for t in tables if "γ of the discrete loop" in t)
    assert f"{100 * design['gamma_check']:.3g}" in hinf_table
    assert f"{100 * design['response_error_fit']:.3g}" in hinf_table
    assert "Full-state against implementable" in text
    assert "gain kept [%]" in text


def test_pdf_has_text_of_every_section(study):
    pypdf = pytest.importorskip("pypdf")
    reader = pypdf.PdfReader(str(study["root"] / "report" / "report.pdf"))
    assert len(reader.pages) > 5
    text = " ".join(" ".join((p.extract_text() or "").split()) for p in reader.pages)
    for _, num, title in SECTIONS:
        assert f"{num} {title}" in text, title
    assert "Figure 1." in text
    assert "AF-AFC" in text


def test_pdftoppm_renders_every_page(study, tmp_path):
    if shutil.which("pdftoppm") is None:
        pytest.skip("pdftoppm not installed (Debian package poppler-utils)")
    pypdf = pytest.importorskip("pypdf")
    pdf = study["root"] / "report" / "report.pdf"
    n = len(pypdf.PdfReader(str(pdf)).pages)
    subprocess.run(
        ["pdftoppm", "-r", "30", "-png", str(pdf), str(tmp_path / "page")],
        check=True,
        capture_output=True,
        timeout=120,
    )
    pages = sorted(tmp_path.glob("page-*.png"))
    assert len(pages) == n
    from PIL import Image

    for page in pages:
        lo, hi = Image.open(page).convert("L").getextrema()
        assert hi - lo > 100, f"{page.name} is blank"


def _chromium(args: list[str], profile: Path) -> subprocess.CompletedProcess:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    assert exe is not None
    return subprocess.run(
        [
            exe,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            "--enable-logging=stderr",
            "--v=0",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


CHECK_SCRIPT = """<script>
window.addEventListener('load', function () {
  var svgs = document.querySelectorAll('figure svg'), drawn = 0;
  svgs.forEach(function (s) {
    var r = s.getBoundingClientRect();
    if (r.width > 100 && r.height > 50 && s.querySelectorAll('path').length > 0) drawn++;
  });
  var imgs = document.images, ok = 0;
  for (var i = 0; i < imgs.length; i++) if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++;
  document.body.setAttribute('data-check',
    'svgs=' + svgs.length + ';drawn=' + drawn + ';imgs=' + imgs.length + ';imgs_ok=' + ok);
});
</script>"""


def test_chromium_loads_report_without_console_errors(study, tmp_path):
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        pytest.skip("chromium not installed (Debian package chromium; .ci/run installs it)")
    html = study["root"] / "report" / "report.html"
    shot = tmp_path / "shot.png"
    res = _chromium(
        [f"--screenshot={shot}", "--window-size=1280,2000", html.resolve().as_uri()],
        tmp_path / "profile1",
    )
    console = [line for line in res.stderr.splitlines() if ":CONSOLE" in line]
    assert not console, console
    assert "Uncaught" not in res.stderr
    assert shot.is_file()
    from PIL import Image

    lo, hi = Image.open(shot).convert("L").getextrema()
    assert hi - lo > 100, "blank screenshot"
    # the same page with a probe script: every figure has a drawn box
    probe = tmp_path / "probe.html"
    probe.write_text(html.read_text().replace("</body>", CHECK_SCRIPT + "</body>"))
    res = _chromium(
        ["--dump-dom", "--virtual-time-budget=10000", probe.resolve().as_uri()],
        tmp_path / "profile2",
    )
    m = re.search(r'data-check="svgs=(\d+);drawn=(\d+);imgs=(\d+);imgs_ok=(\d+)"', res.stdout)
    assert m, res.stderr[-2000:]
    svgs, drawn, imgs, imgs_ok = map(int, m.groups())
    assert svgs == html.read_text().count("<svg ") and svgs > 0
    assert drawn == svgs
    assert imgs_ok == imgs


def test_second_run_reuses_steps_also_after_moving_the_folder(study, tmp_path):
    moved = tmp_path / "moved"
    shutil.copytree(study["root"], moved)
    code, out, _ = run_main(["run", "--quick", "--out", str(moved)])
    for name in [*STEP_FOLDERS, *SENSOR_STEPS]:
        assert f"reuse {name} (inputs unchanged" in out, out
    assert "running" not in out
    # every step cached: the ETA says so and is zero from the first line (issue 28)
    assert re.search(rf"step 1/{N_STEPS}, \d+:\d\d elapsed, ETA 0:00 \({N_STEPS} cached\)", out)
    # nothing changed: the report is reused too, and never rebuilt half
    reuse = f"[{N_STEPS}/{N_STEPS}] reuse report (its result files and code are unchanged)"
    assert reuse in out, out
    assert "report: building" not in out
    record = json.loads((moved / "run.json").read_text())
    assert code == (1 if any(s["status"] == "failed" for s in record["steps"]) else 0)
    # a changed input runs the step again, into a fresh folder
    before = json.loads((moved / "compare-nominal-step" / ".step.json").read_text())
    code, out, _ = run_main(
        [
            "run",
            "--quick",
            "--out",
            str(moved),
            "--duration",
            "0.8",
            "--skip",
            "force,optimize,compare-tuned,compare-nominal-sine,compare-nominal-iso8608,"
            "linear,montecarlo,sensors,tradeoff,report",
        ]
    )
    assert "compare-nominal-step: running ..." in out
    after = json.loads((moved / "compare-nominal-step" / ".step.json").read_text())
    assert after["hash"] != before["hash"]
    manifest = json.loads((moved / "compare-nominal-step" / "manifest.json").read_text())
    assert manifest["arguments"]["duration"] == 0.8


def _partial(study: dict, tmp_path: Path, names: tuple[str, ...]) -> Path:
    root = tmp_path / "partial"
    root.mkdir()
    for name in names:
        shutil.copytree(study["root"] / name, root / name)
    return root


def test_report_names_missing_sections_and_their_commands(study, tmp_path):
    root = _partial(study, tmp_path, ("force", "compare-nominal-step"))
    code, out, err = run_main(["report", "--from", str(root), "--no-pdf"])
    assert code == 0, err
    assert "missing in 5 Optimisation" in out and "study optimize --controller all" in out
    assert "missing in 7 Linear analysis" in out and "study linear --controller all" in out
    assert "missing in 6 Trade-off fronts" in out and "study tradeoff" in out
    assert "missing in 4 Time responses: the comparison on the sine road" in out
    text = (root / "report" / "report.html").read_text()
    for sid, _, _ in SECTIONS:
        assert f'<section id="{sid}">' in text
    assert "<b>Missing:</b> tuning results" in text
    assert "study optimize --controller all" in text
    assert not (root / "report" / "report.pdf").exists()


def test_report_refuses_empty_and_mixed_folders(study, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("nothing here")
    code, _, err = run_main(["report", "--from", str(empty)])
    assert code == 2
    assert "from:" in err and "no study results" in err and "notes.txt" in err
    assert not (empty / "report").exists()
    code, _, err = run_main(["report", "--from", str(tmp_path / "nope")])
    assert code == 2 and "not a folder" in err
    mixed = _partial(study, tmp_path, ("force", "compare-nominal-step"))
    path = mixed / "force" / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["settings"]["params"]["name"] = "alleyne1995"
    manifest["settings"]["params"]["alpha"] = 4.515e13
    path.write_text(json.dumps(manifest))
    code, _, err = run_main(["report", "--from", str(mixed)])
    assert code == 2
    assert "mixes results of different parameter sets" in err
    assert "alleyne1995 in force" in err and "paper in compare-nominal-step" in err
    assert len(err.strip().splitlines()) == 1
    assert not (mixed / "report").exists()


def test_report_never_replaced_by_a_half_written_one(study, tmp_path, monkeypatch):
    root = _partial(study, tmp_path, ("force",))
    code, _, err = run_main(["report", "--from", str(root), "--no-pdf"])
    assert code == 0, err
    html = root / "report" / "report.html"
    first = html.read_bytes()
    (root / "report" / "report.pdf").write_bytes(b"%PDF-earlier")

    from suspension_study.reports import pdf as report_pdf

    def broken(document: str) -> bytes:
        raise report_pdf.PdfUnavailable("simulated: Pango missing")

    monkeypatch.setattr(report_pdf, "render_pdf", broken)
    code, _, err = run_main(["report", "--from", str(root)])
    assert code == 1 and "Pango missing" in err
    assert html.read_bytes() == first
    assert (root / "report" / "report.pdf").read_bytes() == b"%PDF-earlier"
    names = sorted(p.name for p in (root / "report").iterdir() if p.name != MARKER)
    assert names == ["report.html", "report.pdf"]


def test_run_bad_input_exits_2(tmp_path):
    code, _, err = run_main(["run", "--quick", "--out", str(tmp_path / "s"), "--skip", "bogus"])
    assert code == 2 and "skip: unknown step 'bogus'" in err
    code, _, err = run_main(["run", "--out", str(tmp_path / "s"), "--params", "nosuch"])
    assert code == 2 and err.startswith("study run: error: params:")
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_full_length_study_report(tmp_path):
    """Default durations (5 s) with few iterations and samples: the figures of real runs."""
    root = tmp_path / "full"
    code, _, err = run_main(["run", "--out", str(root), "--max-iter", "5", "--n", "32"])
    assert code in (0, 1), err
    text = (root / "report" / "report.html").read_text()
    for sid, _, _ in SECTIONS:
        assert f'<section id="{sid}">' in text
    assert len(text) < 20_000_000  # decimated time series keep the file small


#: User-controlled text with every character HTML gives a meaning to.
EVIL = '<i>x</i> & "q"'


def test_report_escapes_text_from_result_files(study, tmp_path):
    """Text read from result files reaches the HTML escaped: a solver status and message, the
    cost name of a tuning config, the linearisation point and a controller name, each holding
    ``<``, ``&`` and ``"``. Before the fix, a controller name not in the display table went
    into the tuning sentence raw (``<i>x</i>`` rendered as markup)."""
    root = _partial(study, tmp_path, ("force", "compare-nominal-step", "optimize", "linear"))
    path = root / "optimize" / "result.json"
    result = json.loads(path.read_text())
    result["controllers"]["skyhook"].update(success=False, status=EVIL, message=EVIL)
    result["config"]["cost"] = EVIL
    result["controllers"][EVIL] = dict(result["controllers"]["lqr"], success=True)
    path.write_text(json.dumps(result))
    path = root / "linear" / "margins.json"
    margins = json.loads(path.read_text())
    margins["meta"]["at"] = EVIL
    path.write_text(json.dumps(margins))

    code, _, err = run_main(["report", "--from", str(root), "--no-pdf"])
    assert code == 0, err
    text = (root / "report" / "report.html").read_text()
    assert "<i>x</i>" not in text and "&amp;quot;" not in text  # raw, or escaped twice
    escaped = "&lt;i&gt;x&lt;/i&gt; &amp; &quot;q&quot;"
    # status and message, cost name, linearisation point, controller name
    assert text.count(escaped) >= 5, text.count(escaped)


def test_summary_first_lines_answer_which_is_best_and_how_robust(study):
    text = (study["root"] / "report" / "report.html").read_text()
    summary = text[text.index('<section id="summary">') :]
    first = re.sub(r"<[^>]+>", "", summary[: summary.index("Headline comparison")])
    assert "Which is best, and how robust is it" in first
    assert "Lowest RMS body acc.:" in first and "How robust is" in first
    assert "disk margin" in first
    for part in ("Caveats", "The paper's claims", "fragile when disk margin &lt; 0.3"):
        assert part in summary, part


def test_figures_print_at_7_pt_or_more(study):
    """Every text of every inline SVG, scaled to the PDF's text column, is >= 7 pt."""
    from suspension_study.reports.html.drawing import PAGE_WIDTH_PT

    text = (study["root"] / "report" / "report.html").read_text()
    worst = []
    for svg in re.findall(r"<svg\b.*?</svg>", text, re.S):
        width = float(re.search(r'viewBox="0 0 ([0-9.]+) ', svg).group(1))
        sizes = [float(x) for x in re.findall(r"font-size: ([0-9.]+)px", svg)]
        if sizes:
            worst.append(min(sizes) * min(1.0, PAGE_WIDTH_PT / width))
    assert worst and min(worst) >= 6.95, sorted(worst)[:5]


def test_results_command_writes_the_measured_tables(study, tmp_path):
    target = tmp_path / "RESULTS.md"
    code, _, err = run_main(["results", "--from", str(study["root"]), "--out", str(target)])
    assert code == 0, err
    md = target.read_text()
    record = json.loads((study["root"] / "run.json").read_text())
    assert f"commit: `{record['commit']}`" in md and record["machine"] in md
    for title in ("Force loop", "The paper's claims", "Tuned results", "Monte Carlo", "Timings"):
        assert f"## {title}" in md, title
    # numbers come from the files: the tuned AF-AFC cost and the force step's wall time
    res = json.loads((study["root"] / "optimize" / "result.json").read_text())
    cost = res["controllers"]["af-afc"]["cost_final"]
    assert f"{cost:.4g}" in md
    force = next(s for s in record["steps"] if s["name"] == "force")
    assert f"| force | {force['status']} | {force['wall_s']:.3g} |" in md
    # bad input: one line, exit 2, nothing written
    code, _, err = run_main(["results", "--from", str(tmp_path / "nope"), "--out", str(target)])
    assert code == 2 and "from:" in err and "Traceback" not in err
    code, _, err = run_main(["results", "--from", str(study["root"]), "--out", str(tmp_path)])
    assert code == 2 and "out:" in err


# ------------------------------------------------------------------------------ sensors, power


def test_sensor_comparison_matches_a_direct_api_simulation(study):
    """The report's ideal/default-sensor numbers are those of the API on the same case.

    The sensors-compare step and suspension_study.api.simulate run the same closed loop
    (same road, gains, sensor set and noise seed 0; no JIT in both). Measured: identical to
    the last digit; the 1e-9 relative tolerance only allows for a different evaluation
    order, and still catches the ideal run reported as the default one (they differ by 0.1
    to 5 % on the quick study), another noise seed (about 1 %), or unpaired noise.
    The worst disk margin must be api.linearise's with the same sensors within 1e-3
    relative: the API evaluates the loop on a fixed 600-point grid, study linear refines
    the minimum (measured: up to 3e-5 apart); the sensors' filters and delays change the
    margins by 2 to 20 %, so a margin of the wrong sensor model fails.
    """
    import suspension_study as ss
    from suspension_study.reports import conclusions as cc
    from suspension_study.reports.loader import load_study
    from suspension_study.study.config import load_gains_file

    root = study["root"]
    loaded = load_study(root, exclude=(root / "report",))
    effects = {e.controller: e for e in cc.sensor_effects(loaded)}
    assert set(effects) >= {"passive", "skyhook", "lqr", "af", "af-afc"}, effects
    manifest = json.loads((root / "sensors-compare" / "manifest.json").read_text())
    args, road = manifest["arguments"], manifest["road"]
    assert args["sensors"] == "default" and args["noise_seed"] == 0
    gains_file = args.get("gains")
    gains = load_gains_file(gains_file) if gains_file else {}
    spec = ss.RoadSpec(
        "iso8608",
        duration=args["duration"],
        settings={k: road[k] for k in ("road_class", "speed", "seed")},
    )
    for sensors in ("ideal", "default"):
        s = ss.settings("paper", gains=gains, sensors=sensors, noise_seed=0)
        for c in ("skyhook", "af-afc"):
            sim = ss.simulate(c, spec, settings=s)
            e = effects[c]
            want = e.rms_ideal if sensors == "ideal" else e.rms_default
            travel = e.travel_ideal if sensors == "ideal" else e.travel_default
            assert sim.metrics["rms_body_acc"] == pytest.approx(want, rel=1e-9), (c, sensors)
            assert sim.metrics["peak_susp_defl"] == pytest.approx(travel, rel=1e-9), (c, sensors)
            got = ss.linearise(c, settings=s).stability["disk_margin"]  # worst loop
            want_dm = min(v[0 if sensors == "ideal" else 1] for v in e.disk_margins.values())
            assert got == pytest.approx(want_dm, rel=1e-3), (c, sensors)
    # the sensor section and its table are in the report, full-state controllers starred
    text = (root / "report" / "report.html").read_text()
    section = text[text.index('<section id="sensors-power">') :]
    assert "Ideal against default sensors" in section
    assert "<td>AF-AFC*</td>" in section and "<td>skyhook</td>" in section
    assert "full-state" in section
    # and a sentence in the summary, made of the same numbers
    summary = text[: text.index('<section id="setup">')]
    assert "With default sensors instead of ideal ones" in summary
    assert f"AF-AFC* {effects['af-afc'].rms_change_ideal_pct:+.0f} %" in summary


def test_power_table_has_si_columns_and_the_runs_numbers(study, tmp_path):
    """Mean/peak power [W] and energy [J/km] per controller, from the ISO road's metrics.json."""
    from suspension_study.reports.power_sensor_tables import POWER_HEADER

    root = study["root"]
    assert POWER_HEADER[1:4] == (
        "mean hydraulic power [W]",
        "peak hydraulic power [W]",
        "energy per km [J/km]",
    )
    metrics = json.loads((root / "compare-tuned-iso8608" / "metrics.json").read_text())
    m = metrics["skyhook"]
    # energy per km = mean power x time / distance (20 m/s): a closed-form check of the units
    assert m["energy_per_km"] == pytest.approx(m["mean_hydraulic_power"] / 20.0 * 1000.0, rel=1e-6)
    row = [
        "skyhook",
        f"{m['mean_hydraulic_power']:.0f}",
        f"{m['peak_hydraulic_power']:.0f}",
        f"{m['energy_per_km']:.0f}",
    ]
    text = (root / "report" / "report.html").read_text()
    section = text[text.index('<section id="sensors-power">') :]
    for h in POWER_HEADER:
        assert f"<th>{h}</th>" in section, h
    assert "".join(f"<td>{c}</td>" for c in row[:1]) in section
    for cell in row[1:]:
        assert f"<td>{cell}</td>" in section, cell
    assert "Power on the ISO 8608 road" in text[: text.index('<section id="setup">')]
    target = tmp_path / "RESULTS.md"
    code, _, err = run_main(["results", "--from", str(root), "--out", str(target)])
    assert code == 0, err
    md = target.read_text()
    assert "## Hydraulic power" in md and "## Ideal against default sensors" in md
    assert "| " + " | ".join(POWER_HEADER) + " |" in md
    assert "| " + " | ".join(row) + " |" in md


def test_skip_sensors_group():
    from suspension_study.study.pipeline import parse_skip, plan_steps

    names = [s.name for s in plan_steps(None, None, 8, True, True)]
    assert names[-3:] == ["sensors-compare", "sensors-linear", "tradeoff"]
    assert parse_skip("sensors", names) == {"sensors-compare", "sensors-linear"}
