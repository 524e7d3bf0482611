"""Report assembly: the results in a study folder to report.html and report.pdf.

Reads only files (:mod:`reports.loader`), never simulates. Says which sections have no
results and which command would produce them, in the terminal and in the report. Refuses
a folder without results and one whose results come from different parameter sets. Both
files are written to temporary names and renamed into place only when both are complete
(:func:`study.infra.output.write_atomically`), so a report is never replaced by a half-written one.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import shlex
import time
from pathlib import Path

from suspension_study.models import registry
from suspension_study.models.catalog import make_controller
from suspension_study.models.metrics import ACTUATOR_METRIC_UNITS, METRIC_DESCRIPTIONS, METRIC_UNITS
from suspension_study.models.parameters import PARAM_DESCRIPTIONS, PARAM_UNITS, PARAMETER_SETS
from suspension_study.reports.html import SECTIONS, Missing, ReportContext
from suspension_study.reports.html.document import build_documents
from suspension_study.reports.loader import Study, load_study
from suspension_study.reports.view_data import CACHE
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.infra.output import (
    claim_out,
    claim_out_file,
    versions,
    write_atomically,
)
from suspension_study.study.infra.provenance import git_commit, machine_description
from suspension_study.study.pipeline import (
    OUTPUT_ONLY,
    SENSOR_ROAD,
    SENSORS,
    ReportBuilder,
    plan_steps,
)
from suspension_study.study.scenarios import DEFAULT_SCENARIOS

#: Report file names.
HTML_NAME = "report.html"
PDF_NAME = "report.pdf"


# ------------------------------------------------------------------------------ checks


def _check_not_empty(study: Study, root: Path) -> None:
    if not study.empty:
        return
    entries = sorted(p.name + ("/" if p.is_dir() else "") for p in root.iterdir())
    shown = ", ".join(entries[:8]) + (", ..." if len(entries) > 8 else "")
    found = f"it holds {len(entries)} entries ({shown})" if entries else "it is empty"
    problems = f"; {study.notes[0]}" if study.notes else ""
    raise UserError(
        f"from: {root} has no study results: no result folder of force-tracking, optimize, "
        f"compare, linear or montecarlo (a folder with manifest.json); {found}{problems}; "
        f"run 'study run --out {root}' to produce them"
    )


def _check_one_parameter_set(study: Study, root: Path) -> None:
    sets = study.parameter_sets()
    if len(sets) <= 1:
        return
    names = [k.split(" (", 1)[0] for k in sets]
    parts = []
    for i, folders in enumerate(sets.values()):
        label = names[i] if names.count(names[i]) == 1 else f"{names[i]} (other values, #{i + 1})"
        shown = ", ".join(folders[:6]) + (", ..." if len(folders) > 6 else "")
        parts.append(f"{label} in {shown}")
    raise UserError(
        f"from: {root} mixes results of different parameter sets: {'; '.join(parts)}; "
        "re-run the odd ones with the same --params, or report each set from its own folder"
    )


# ------------------------------------------------------------------------------ what is missing


def _params_arg(study: Study) -> str:
    for f in study.folders:
        p = f.arguments.get("params")
        if p:
            return str(p)
    return "paper"


def _step_parts(study: Study) -> dict[str, tuple[str, str, bool]]:
    """``study run``'s step -> (report section, what it gives, whether the study has it)."""
    parts = {
        "force": ("force-tracking", "force-tracking results", study.force is not None),
        "optimize": ("optimisation", "tuning results", study.optimize is not None),
        "linear": ("linear", "linear-analysis results", study.linear is not None),
        "sensors-compare": (
            "sensors-power",
            f"the comparison on the {SENSOR_ROAD} road with {SENSORS} sensors",
            bool(study.sensor_comparisons),
        ),
        "sensors-linear": (
            "sensors-power",
            f"the margins with {SENSORS} sensors",
            study.sensor_linear is not None,
        ),
        "montecarlo": ("monte-carlo", "Monte Carlo results", study.montecarlo is not None),
        "tradeoff": ("tradeoff", "trade-off fronts", study.tradeoff is not None),
    }
    for kind in ("nominal", "tuned"):
        for road in DEFAULT_SCENARIOS:
            parts[f"compare-{kind}-{road}"] = (
                "time-responses",
                f"the comparison on the {road} road with {kind} gains",
                study.comparison(road, kind == "tuned") is not None,
            )
    return parts


def missing_parts(study: Study, root: Path) -> list[Missing]:
    """The sections (or parts) without results and the commands that would produce them.

    The commands are ``study run``'s own steps (:func:`study.pipeline.plan_steps`, at the
    study's scenario length when its comparisons share one), with this study's parameter
    set and, for the steps that take them, its tuned gains.
    """
    params = _params_arg(study)
    pa = [] if params == "paper" else ["--params", params]
    gains = root / "optimize" / "gains.toml"
    if study.optimize is not None:
        gains = study.optimize.folder.path / "gains.toml"
    durations = {c.duration for c in study.comparisons if c.duration is not None}
    duration = durations.pop() if len(durations) == 1 else None
    out: list[Missing] = []
    if not study.comparisons:
        out.append(
            Missing(
                "summary",
                "comparison results for the headline table",
                shlex.join(["study", "run", "--out", str(root), *pa]),
            )
        )
    parts = _step_parts(study)
    steps = plan_steps(None if duration == 5 else duration, None, 500, False, False)
    for step in steps:
        if step.name not in parts or parts[step.name][2]:
            continue
        section, what, _ = parts[step.name]
        argv = ["study", step.command, *(a for a in step.argv if a not in OUTPUT_ONLY), *pa]
        if step.tuned and (step.needs_gains or gains.is_file()):
            argv += ["--gains", str(gains)]
        if step.needs_gains and not gains.is_file():
            what += " (after the tuning)"
        argv += ["--out", str(root / step.name)]
        out.append(Missing(section, what, shlex.join(argv)))
    return out


# ------------------------------------------------------------------------------ context


def _controllers(study: Study) -> dict[str, dict]:
    """Structure and nominal gains of every controller (values from the nominal runs)."""
    nominal: dict[str, dict[str, float]] = {}
    for cm in study.comparisons:
        if not cm.tuned:
            for c, g in cm.gains.items():
                nominal.setdefault(c, g or {})
    base = PARAMETER_SETS["paper"]
    out = {}
    for name in registry.comparison_names():
        try:
            controller = make_controller(name, base)
        except Exception:  # describing a controller must never stop the report
            continue
        summary = registry.entry(name).summary
        values = nominal.get(name, {})
        out[name] = {
            "summary": summary,
            "gains": [
                {
                    "name": s.name,
                    "default": values.get(s.name, s.default),
                    "unit": "" if s.unit == "1" else s.unit,
                    "description": s.description,
                    "tunable": s.tunable,
                    "lower": s.lower,
                    "upper": s.upper,
                    "derived": s.derived,
                }
                for s in controller.gains
            ],
        }
    return out


def _builder_versions() -> dict[str, str]:
    return versions(("suspension-study", "matplotlib", "pandas", "weasyprint"))


def report_context(study: Study, root: Path) -> ReportContext:
    """Model facts and the missing parts, as plain data for :func:`reports.html.build_html`."""
    return ReportContext(
        param_units=dict(PARAM_UNITS),
        param_descriptions=dict(PARAM_DESCRIPTIONS),
        parameter_sets={
            name: {"values": p.as_dict(), "provenance": dict(p.provenance)}
            for name, p in PARAMETER_SETS.items()
        },
        metric_units={**METRIC_UNITS, **ACTUATOR_METRIC_UNITS},
        metric_descriptions=dict(METRIC_DESCRIPTIONS),
        controllers=_controllers(study),
        missing=missing_parts(study, root),
        generated_at=time.strftime("%Y-%m-%d %H:%M:%S %z"),
        builder_versions=_builder_versions(),
    )


# ------------------------------------------------------------------------------ build


def default_workers() -> int:
    """Processes that draw the report's figures: 2, or 1 on a one-CPU machine."""
    import os

    return max(1, min(2, os.cpu_count() or 1))


def build_report(
    source: str | Path,
    out: str | Path | None = None,
    pdf: bool = True,
    workers: int | None = None,
) -> list[Path]:
    """Build the report of the study in ``source`` into ``out``.

    Parameters
    ----------
    source : path
        Study folder.
    out : path, optional
        Report folder (default ``<source>/report``).
    pdf : bool
        Also write report.pdf (WeasyPrint).
    workers : int, optional
        Processes that draw the figures not in the figure cache (default
        :func:`default_workers`; 1 draws them in this process).

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    UserError
        ``source`` is not a folder, has no results, or mixes parameter sets.
    RunFailed
        The PDF cannot be rendered (WeasyPrint or Pango missing); nothing is written.
    """
    root = Path(source)
    if not root.is_dir():
        raise UserError(f"from: {root} is not a folder")
    target = Path(out) if out is not None else root / "report"
    claim = claim_out(target, "report")
    from suspension_study.reports.pdf import PdfJob, PdfUnavailable

    # the PDF's process starts now: WeasyPrint's import runs while the study is read
    with PdfJob() if pdf else contextlib.nullcontext() as job:
        study = load_study(root, exclude=(target,))
        _check_not_empty(study, root)
        _check_one_parameter_set(study, root)
        views = study.views = _ViewsInBackground(study)
        ctx = report_context(study, root)
        try:
            docs = build_documents(
                study,
                ctx,
                cache=root / CACHE / "figures",
                key_base=_figure_key_base(),
                section_keys=section_keys(study),
                workers=default_workers() if workers is None else workers,
                on_pdf=job.submit if job is not None else None,
            )
        finally:
            views.close()
        files = {HTML_NAME: docs.html.encode("utf-8")}
        print(f"report: {docs.figures} figures, {docs.reused} reused from the cache", flush=True)
        if job is not None:
            try:
                files[PDF_NAME] = job.result()
            except PdfUnavailable as exc:
                raise RunFailed(f"pdf: {exc}; or add --no-pdf for the HTML report only") from None
            except RuntimeError as exc:
                raise RunFailed(f"pdf: WeasyPrint failed: {exc}; nothing was written") from None
    written = claim.write(files)
    _print_sections(study, ctx.missing)
    if not pdf and (target / PDF_NAME).exists():
        print(f"note: {target / PDF_NAME} is from an earlier build (--no-pdf)")
    return written


#: Result folders (by command) whose files each report section reads; None: all of them.
SECTION_INPUTS: dict[str, tuple[str, ...] | None] = {
    "summary": None,
    "setup": None,
    "force-tracking": ("force-tracking",),
    "time-responses": ("compare", "optimize"),
    "optimisation": ("optimize",),
    "linear": ("linear", "montecarlo", "optimize"),
    "monte-carlo": ("montecarlo",),
    "sensors-power": ("compare", "linear", "optimize"),
    "reproducibility": None,
}


def folder_digest(path: Path) -> str:
    """SHA-256 of every file in a result folder (names and bytes; hidden files left out)."""
    h = hashlib.sha256()
    for f in sorted(path.rglob("*")):
        rel = f.relative_to(path)
        if not f.is_file() or any(part.startswith(".") for part in rel.parts):
            continue
        h.update(str(rel).encode() + b"\0")
        h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()


def section_keys(study: Study) -> dict[str, str]:
    """Section id -> digest of the result folders it reads (:data:`SECTION_INPUTS`)."""
    digests = {f.name: (f.command, folder_digest(f.path)) for f in study.folders}
    out = {}
    for sid, commands in SECTION_INPUTS.items():
        h = hashlib.sha256()
        for name, (command, d) in sorted(digests.items()):
            if commands is None or command in commands:
                h.update(f"{name}:{d}\n".encode())
        out[sid] = h.hexdigest()
    return out


def _figure_key_base() -> str:
    from suspension_study.study.pipeline import package_version

    return package_version() + json.dumps(_builder_versions(), sort_keys=True)


def _attach_views(study: Study) -> None:
    """Control-view tables for the report (cached; a failure only leaves them out)."""
    from suspension_study.reports.view_data import control_views

    try:
        views = control_views(study)
    except Exception as exc:  # the views must never stop the report
        study.notes.append(f"control views not computed: {type(exc).__name__}: {exc}")
        return
    if views is not None:
        study.views["loops"], study.views["scatter_bode"] = views


class _ViewsInBackground(dict):
    """``study.views`` while a forked process computes them; the first read waits for them.

    The views (loop responses and scattered-plant Bode, :mod:`reports.view_data`) are
    read by the linear section only, so the context and the sections before it are built
    meanwhile on the other core. Without fork, or with the views in their cache already,
    they are attached at once (:func:`_attach_views`).
    """

    def __init__(self, study: Study) -> None:
        super().__init__()
        from suspension_study.reports.view_data import views_cached
        from suspension_study.study.infra import forking

        self._study = study
        self._proc = None
        if views_cached(study) or not forking.can_fork():
            _attach_views(study)
            self.update(study.views)
        else:
            self._proc = forking.Child(_views_child, study)

    def _collect(self) -> None:
        if self._proc is None:
            return
        child, self._proc = self._proc, None
        try:
            kind, value = child.recv("control views")
        except RuntimeError as exc:
            kind, value = "error", str(exc)
        finally:
            child.close()
        if kind == "error":
            self._study.notes.append(f"control views not computed: {value}")
        elif value is not None:
            self["loops"], self["scatter_bode"] = value

    def close(self) -> None:
        """End the process if nobody waited for it (the report stopped early)."""
        if self._proc is not None:
            self._proc.close()
            self._proc = None

    def get(self, key: str, default: object = None) -> object:  # type: ignore[override]
        self._collect()
        return super().get(key, default)

    def __getitem__(self, key: str) -> object:
        self._collect()
        return super().__getitem__(key)

    def __contains__(self, key: object) -> bool:
        self._collect()
        return super().__contains__(key)


def _views_child(conn: object, study: Study) -> None:
    """The views' process: compute (and cache) them, send ("ok", views) or ("error", text)."""
    from suspension_study.reports.view_data import control_views

    try:
        answer: tuple = ("ok", control_views(study))
    except Exception as exc:  # the views must never stop the report
        answer = ("error", f"{type(exc).__name__}: {exc}")
    with contextlib.suppress(OSError):
        conn.send(answer)  # type: ignore[attr-defined]


def _print_sections(study: Study, missing: list[Missing]) -> None:
    have = {
        "summary": bool(study.comparisons),
        "setup": True,
        "force-tracking": study.force is not None,
        "time-responses": bool(study.comparisons),
        "optimisation": study.optimize is not None,
        "tradeoff": study.tradeoff is not None,
        "linear": study.linear is not None,
        "monte-carlo": study.montecarlo is not None,
        "sensors-power": bool(study.sensor_comparisons),
        "reproducibility": True,
    }
    with_data = [f"{n} {t}" for sid, n, t in SECTIONS if have[sid]]
    print(f"report: sections with results: {', '.join(with_data)}")
    for sid, n, t in SECTIONS:
        for m in missing:
            if m.section == sid:
                how = f"; run: {m.command}" if m.command else ""
                print(f"report: missing in {n} {t}: {m.what}{how}")
    for line in study.notes:
        print(f"report: note: {line}")


# ------------------------------------------------------------------------------ RESULTS.md


def build_results(source: str | Path, out: str | Path) -> Path:
    """Write the measured tables of a study folder as Markdown (docs/RESULTS.md).

    The commit, machine and load are the ones ``study run`` recorded in run.json; where it
    recorded none (an older run) the current checkout and machine are given, marked so.

    Parameters
    ----------
    source : path
        Study folder (``study run --out``).
    out : path
        Markdown file to write (atomically; its folder must exist).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    UserError
        ``source`` has no results, mixes parameter sets, or ``out`` is a folder or in a
        missing folder.
    """
    from suspension_study.reports.results_md import GENERATED_BY, results_markdown

    root = Path(source)
    if not root.is_dir():
        raise UserError(f"from: {root} is not a folder")
    target = claim_out_file(out, GENERATED_BY)
    study = load_study(root)
    _check_not_empty(study, root)
    _check_one_parameter_set(study, root)
    ctx = report_context(study, root)
    rec = study.run_record or {}
    here = " (of the `study results` command: the run recorded none)"
    provenance = {
        "source": root,
        "command": rec.get("command", "?"),
        "started_at": rec.get("started_at", "?"),
        "commit": rec.get("commit") or git_commit() + here,
        "machine": rec.get("machine") or machine_description() + here,
        "load": rec.get("load_average") or "not recorded",
        "generated_at": time.strftime("%Y-%m-%d %H:%M:%S %z"),
    }
    specs = {c: list(info.get("gains", [])) for c, info in ctx.controllers.items()}
    text = results_markdown(study, specs, provenance)
    write_atomically({target: text.encode("utf-8")})
    return target


def section_digests(out: Path) -> dict[str, str]:
    """What each section of the report of study folder ``out`` reads, as digests (the
    report folder itself left out): ``study run``'s cache key of its report step."""
    return section_keys(load_study(out, exclude=(out / "report",)))


def _build_study_report(out: Path, report: Path, pdf: bool) -> list[Path]:
    return build_report(out, report, pdf=pdf)


#: The report ``study run`` builds, handed to :func:`study.pipeline.run_study`.
STUDY_REPORT = ReportBuilder(build=_build_study_report, sections=section_digests)
