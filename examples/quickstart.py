"""Quick start of the Python API: simulate, compare, linearise, add a controller.

Run with ``python examples/quickstart.py`` (a few seconds: 1 s roads, CasADi's virtual
machine). Every number printed comes from the simulation; units are SI.
"""

from __future__ import annotations

from dataclasses import replace

import suspension_study as ss
from suspension_study.models import controllers as ctl


def main() -> None:
    s = ss.settings("paper", dt=1e-3)
    step = ss.RoadSpec("step", duration=1.0, settings={"height": 0.05, "t_step": 0.2})

    # one controller on one road: time series and metrics
    run = ss.simulate("skyhook", step, settings=s)
    series = run.to_pandas()
    columns = ", ".join(series.columns[:6])
    print(f"skyhook on a 5 cm step: {len(series)} samples, columns {columns} ...")
    print(f"  RMS body acceleration {run.metrics['rms_body_acc']:.3f} m/s^2")

    # several controllers on the same road: one row per controller
    table = ss.compare(["passive", "skyhook", "lqr"], step, settings=s).to_pandas()
    print(table[["rms_body_acc", "peak_susp_defl", "iso2631_awk"]].to_string(float_format="%.4g"))

    # the closed loop linearised at rest: poles and margins
    lin = ss.linearise("lqr", settings=s)
    poles = lin.to_pandas()
    print(
        f"LQR loop: {len(poles)} poles, stable {lin.stability['stable']}, "
        f"largest |z| {lin.stability['max_abs_pole']:.4f}"
    )

    # a controller from outside the package: a softer skyhook under its own name
    ss.register_controller(
        "soft-skyhook",
        lambda params, ts: replace(ctl.skyhook(ts), name="soft-skyhook"),
        label="soft skyhook",
        colour="#8c564b",
        summary="skyhook with half the nominal damping",
    )
    soft = ss.settings("paper", gains={"soft-skyhook": {"c_sky": 1250.0}})
    mine = ss.simulate("soft-skyhook", step, settings=soft)
    print(f"soft skyhook: RMS body acceleration {mine.metrics['rms_body_acc']:.3f} m/s^2")
    ss.unregister_controller("soft-skyhook")


if __name__ == "__main__":
    main()
