"""Report section 10: reproducibility (commands, parameters, seeds, versions)."""

from __future__ import annotations

from suspension_study.reports.html.common import Figures, Raw, ReportContext, esc, fmt, table
from suspension_study.reports.loader import Study


def _reproducibility(study: Study, ctx: ReportContext, figs: Figures) -> str:
    out = []
    rows = []
    for f in study.folders:
        rec = f.record or {}
        code = rec.get("exit_code")
        rows.append(
            [
                f.name,
                Raw(f"<code>{esc(f.command_line)}</code>"),
                f.manifest.get("started_at", "-"),
                f.wall_s,
                "-" if code is None else code,
            ]
        )
    out.append(
        table(
            ["result", "command", "started", "wall [s]", "exit"],
            rows,
            caption="The command that produced each result (from .step.json, or the manifest).",
            cls="wrap small commands",
        )
    )
    rr = study.run_record
    if rr:
        srows = [
            [
                s.get("name"),
                s.get("status"),
                s.get("wall_s"),
                "-" if s.get("exit_code") is None else s.get("exit_code"),
                (s.get("hash") or "")[:12],
                s.get("message", ""),
            ]
            for s in rr.get("steps", [])
        ]
        out.append(
            f"<p>Last <code>{esc(rr.get('command', 'study run'))}</code> started "
            f"{esc(rr.get('started_at', '?'))}; {fmt(rr.get('wall_s'))} s of wall time up to "
            "the report.</p>"
        )
        out.append(
            table(
                ["step", "status", "wall [s]", "exit", "input hash", "message"],
                srows,
                caption="Steps of the last study run (reused: inputs unchanged, "
                "results taken from the folder).",
                cls="wrap small",
            )
        )
    out.append(_params_and_seeds(study))
    out.append(_versions_table(study, ctx))
    if study.notes:
        out.append(
            "<h3>Notes from reading the folder</h3><ul class='small'>"
            + "".join(f"<li>{esc(n)}</li>" for n in study.notes)
            + "</ul>"
        )
    return "".join(out)


def _params_and_seeds(study: Study) -> str:
    rows = []
    for f in study.folders:
        a = f.arguments
        seeds = []
        if f.manifest.get("seed") is not None:
            seeds.append(f"road seed {f.manifest['seed']}")
        if f.command in ("optimize", "montecarlo") and a.get("seed") is not None:
            seeds.append(f"{'start' if f.command == 'optimize' else 'sampling'} seed {a['seed']}")
        inputs = (f.record or {}).get("inputs", {})
        params = str(a.get("params", f.params_name or "-"))
        if "params" in inputs:
            params += f" (sha256 {inputs['params'][:12]})"
        gains = a.get("gains") or "nominal"
        if "gains" in inputs:
            gains = f"{gains} (gains sha256 {inputs['gains'][:12]})"
        rows.append([f.name, params, gains, ", ".join(seeds) or "-"])
    if not rows:
        return ""
    return "<h3>Parameter files, gains and seeds</h3>" + table(
        ["result", "parameters", "gains", "seeds"], rows, cls="wrap small"
    )


def _versions_table(study: Study, ctx: ReportContext) -> str:
    per: dict[str, dict[str, str]] = {}
    for f in study.folders:
        for k, v in (f.manifest.get("versions") or {}).items():
            per.setdefault(k, {})[f.name] = str(v)
        for k, v in (f.manifest.get("extra_versions") or {}).items():
            per.setdefault(k, {})[f.name] = str(v)
    rows = []
    for pkg, by in per.items():
        values = sorted(set(by.values()))
        cell = values[0] if len(values) == 1 else "; ".join(f"{v} ({k})" for k, v in by.items())
        rows.append([pkg, cell, ctx.builder_versions.get(pkg, "")])
    for pkg, v in ctx.builder_versions.items():
        if pkg not in per:
            rows.append([pkg, "-", v])
    return "<h3>Versions</h3>" + table(
        ["package", "used by the results", "used to build this report"], rows, cls="small"
    )
