"""The report's control-view data: loop frequency responses and scattered-plant Bode.

``study linear`` writes margins, poles and road-path magnitudes; the report's control views
need more: the loop transfers L(e^{jωTs}) of the force loop and the outer loop (for the
loop-gain Bode with phase, S, T and the Nyquist plot) and the road-to-body-acceleration
response of plants scattered as in the Monte Carlo, overlaid on the nominal one. This
module computes both from the same symbolic closed loop (:mod:`models.linearize`), with
the parameter set, gains and discretisation the linear step recorded in its manifest, and
the plants of the first :data:`N_SCATTER` Monte Carlo samples (their parameter columns).

The tables are written to ``<study>/.report-cache/views-<key>/`` (hidden, so the loader
never takes them for results), keyed by a hash of the inputs (linear manifest, gains file,
Monte Carlo samples, package code): a second report build reads them back in
milliseconds. Columns (SI units):

- ``loops.parquet``: ``controller, loop, freq_hz, re, im`` (L, negative feedback 1 + L);
- ``scatter_bode.parquet``: ``controller, sample, freq_hz, mag`` of road -> body acceleration
  [(m/s²)/m], ``sample = -1`` for the nominal plant.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from suspension_study.models.catalog import make_loop
from suspension_study.models.linearize import (
    LinearisationError,
    frequency_response,
    linearise,
    loop_transfers,
)
from suspension_study.models.parameters import PARAM_NAMES
from suspension_study.reports.loader import Study

#: Scattered plants overlaid on the nominal Bode.
N_SCATTER: int = 20
#: Frequency points of the loop responses (log-spaced, 0.05 Hz to 0.999 of Nyquist).
N_FREQ: int = 400
#: Controllers whose scattered-plant Bode is computed (where present).
SCATTER_CONTROLLERS: tuple[str, ...] = ("passive", "lqr", "af", "af-afc", "skyhook")
CACHE = ".report-cache"


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(hashlib.sha256(p).digest())
    return h.hexdigest()[:20]


def _read(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except OSError:
        return b""


def views_key(study: Study) -> str | None:
    """Cache key of the views of ``study`` (None without a linear result)."""
    from suspension_study.study.pipeline import package_version

    lin = study.linear
    if lin is None:
        return None
    gains = lin.folder.arguments.get("gains")
    mc = study.montecarlo
    samples = _read(mc.folder.path / "samples.parquet") if mc is not None else b""
    return _digest(
        json.dumps(lin.folder.manifest, sort_keys=True).encode(),
        _read(Path(gains)) if gains else b"",
        samples,
        package_version().encode(),
    )


def compute_views(study: Study) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Loop responses and scattered-plant Bode of the controllers of the linear analysis."""
    from suspension_study.study.config import load_gains_file, load_params

    lin = study.linear
    if lin is None:
        raise ValueError("linear: no linear analysis to compute the control views from")
    args = lin.folder.arguments
    settings = lin.folder.manifest.get("settings", {}) or {}
    params = load_params(str(args.get("params") or "paper"))
    gains_all = load_gains_file(args.get("gains")) if args.get("gains") else {}
    dt = float(settings.get("dt", args.get("dt", 1e-3)))
    n_sub = int(settings.get("substeps", args.get("substeps", 4)))
    smooth = bool(settings.get("smooth", not args.get("exact", False)))
    controllers = [c for c in lin.margins if c != "meta"]
    freq = np.logspace(np.log10(0.05), np.log10(0.999 * 0.5 / dt), N_FREQ)
    loops, bodes = [], []
    samples = None
    mc = study.montecarlo
    if mc is not None and mc.samples is not None and "sample" in mc.samples:
        cols = [p for p in PARAM_NAMES if p in mc.samples]
        first = mc.samples.drop_duplicates("sample").sort_values("sample").head(N_SCATTER)
        samples = [(int(r["sample"]), {p: float(r[p]) for p in cols}) for _, r in first.iterrows()]
    for c in controllers:
        loop = make_loop(c, params, dt, n_sub, smooth)
        gains = gains_all.get(c)
        try:
            lts = loop_transfers(loop, params, gains)
        except LinearisationError:
            lts = {}
        for name, lt in lts.items():
            r = lt.response(2 * np.pi * freq)
            loops.append(
                pd.DataFrame(
                    {"controller": c, "loop": name, "freq_hz": freq, "re": r.real, "im": r.imag}
                )
            )
        if c not in SCATTER_CONTROLLERS:
            continue
        plants = [(-1, params)]
        for k, values in samples or []:
            plants.append((k, params.with_values(**values)))
        for k, p in plants:
            try:
                model = linearise(loop, p, gains)
            except LinearisationError:
                continue
            fr = frequency_response(model, freq, ("road_to_body_acc",))
            bodes.append(
                pd.DataFrame({"controller": c, "sample": k, "freq_hz": freq, "mag": fr["mag"]})
            )
    cols_l = ["controller", "loop", "freq_hz", "re", "im"]
    cols_b = ["controller", "sample", "freq_hz", "mag"]
    return (
        pd.concat(loops, ignore_index=True) if loops else pd.DataFrame(columns=cols_l),
        pd.concat(bodes, ignore_index=True) if bodes else pd.DataFrame(columns=cols_b),
    )


def views_cached(study: Study) -> bool:
    """Whether the views of ``study`` are in the cache already (or there are none to make)."""
    key = views_key(study)
    if key is None:
        return True
    folder = study.root / CACHE / f"views-{key}"
    return (folder / "loops.parquet").is_file() and (folder / "scatter_bode.parquet").is_file()


def control_views(study: Study) -> tuple[pd.DataFrame, pd.DataFrame] | None:
    """The views of ``study``, from the cache when its inputs are unchanged (else computed).

    Returns None without a linear analysis. A cache that cannot be written (read-only
    folder) only costs the recomputation next time.
    """
    key = views_key(study)
    if key is None:
        return None
    folder = study.root / CACHE / f"views-{key}"
    lp, bp = folder / "loops.parquet", folder / "scatter_bode.parquet"
    if lp.is_file() and bp.is_file():
        try:
            return pd.read_parquet(lp), pd.read_parquet(bp)
        except Exception:  # a broken cache file is recomputed
            pass
    loops, bode = compute_views(study)
    try:
        tmp = folder.with_name(folder.name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        loops.to_parquet(tmp / "loops.parquet")
        bode.to_parquet(tmp / "scatter_bode.parquet")
        for old in folder.parent.glob("views-*"):
            if old != tmp:
                shutil.rmtree(old, ignore_errors=True)
        tmp.rename(folder)
    except OSError:
        pass
    return loops, bode
