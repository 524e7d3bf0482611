"""Report section 3: force tracking of the PI force loop (paper Fig. 8)."""

from __future__ import annotations

from suspension_study.reports.figures import (
    decimate,
    force_tracking_figure,
)
from suspension_study.reports.html.common import MAX_POINTS, Figures, ReportContext, fmt, table
from suspension_study.reports.loader import Study, finite


def _force(study: Study, ctx: ReportContext, figs: Figures) -> str:
    ft = study.force
    if ft is None:
        return ""
    out = []
    a = ft.folder.arguments
    gains = ft.folder.manifest.get("gains", {})
    rows = []
    for sig, m in ft.metrics.items():
        rows.append(
            [
                sig,
                m.get("rms_error"),
                100 * m["rms_error_rel"] if finite(m.get("rms_error_rel")) else None,
                m.get("peak_error"),
                1000 * m["lag"] if finite(m.get("lag")) else None,
                1000 * m["max_valve_current"] if finite(m.get("max_valve_current")) else None,
            ]
        )
    out.append(
        table(
            [
                "signal",
                "RMS error [N]",
                "RMS error [%]",
                "peak error [N]",
                "lag [ms]",
                "max i_v [mA]",
            ],
            rows,
            caption=f"Force tracking of {fmt(a.get('amplitude'))} N commands at "
            f"{fmt(a.get('frequency'))} Hz (Kp = {fmt(gains.get('Kp'))}, Ki = "
            f"{fmt(gains.get('Ki'))}; metrics after {fmt(a.get('settle'))} s).",
        )
    )
    sine = ft.metrics.get("sine", {})
    if finite(sine.get("rms_error_rel")):
        out.append(
            f"<p>On the sine command the PI force loop tracks with "
            f"{100 * sine['rms_error_rel']:.0f} % RMS error"
            + (f" and a lag of {1000 * sine['lag']:.0f} ms" if finite(sine.get("lag")) else "")
            + ".</p>"
        )
    if ft.frames:
        frames = {k: decimate(v, MAX_POINTS) for k, v in ft.frames.items()}
        out.append(
            figs.safe(
                lambda: force_tracking_figure(frames),
                "Desired and actual actuator force for sine, square and sawtooth commands "
                "(paper Fig. 8).",
            )
        )
    return "".join(out)
