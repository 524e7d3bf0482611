"""Frequency responses of the linearised closed loop: road-to-output paths, Wk weighting."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from suspension_study.models.linearize.model import PATHS, LinearisationError, LinearModel
from suspension_study.models.metrics import wk_magnitude, wk_weighting_tf


def _check_freq(freq_hz: np.ndarray, dt: float) -> np.ndarray:
    f = np.asarray(freq_hz, dtype=float).ravel()
    if f.size == 0 or not np.all(np.isfinite(f)) or np.any(f <= 0):
        raise LinearisationError("freq_hz: must be a non-empty array of finite frequencies > 0")
    if dt > 0 and np.max(f) >= 0.5 / dt:
        raise LinearisationError(
            f"freq_hz: must be below the Nyquist frequency {0.5 / dt:g} Hz, got {np.max(f):g}"
        )
    return f


def check_paths(paths: Sequence[str] | None) -> tuple[str, ...]:
    """Validate transfer path names (default: all of :data:`PATHS`)."""
    if paths is None:
        return tuple(PATHS)
    if isinstance(paths, str):
        paths = [paths]
    out = tuple(paths)
    if not out:
        raise LinearisationError(f"paths: give at least one path (allowed: {', '.join(PATHS)})")
    for name in out:
        if name not in PATHS:
            raise LinearisationError(
                f"paths: unknown transfer path {name!r} (allowed: {', '.join(PATHS)})"
            )
    return out


def wk_response(freq_hz: np.ndarray) -> np.ndarray:
    """Complex analog Wk weighting: magnitude ``wk_magnitude``, phase of ``wk_weighting_tf``."""
    f = np.asarray(freq_hz, dtype=float)
    num, den = wk_weighting_tf()
    s = 2j * np.pi * f
    phase = np.angle(np.polyval(num, s) / np.polyval(den, s))
    return wk_magnitude(f) * np.exp(1j * phase)


def complex_response(model: LinearModel, freq_hz: np.ndarray) -> np.ndarray:
    """Complex frequency response of every output to z_r, shape (n_outputs, n_freq).

    ``C (zI - A)^-1 B + D`` at ``z = exp(j w Ts)`` (discrete) or ``s = j w`` (continuous),
    ``w = 2 pi f``, one batched linear solve over the frequencies (numpy only; the tests
    check it against python-control's ``StateSpace.frequency_response``).
    """
    f = _check_freq(freq_hz, model.dt)
    w = 2 * np.pi * f
    z = np.exp(1j * w * model.dt) if model.dt > 0 else 1j * w
    a = np.asarray(model.A, dtype=float)
    b = np.asarray(model.B, dtype=float)
    n = a.shape[0]
    x = np.linalg.solve(z[:, None, None] * np.eye(n) - a, np.broadcast_to(b, (z.size, *b.shape)))
    h = np.asarray(model.C) @ x + np.asarray(model.D)  # (n_freq, n_outputs, n_inputs)
    return np.ascontiguousarray(h[:, :, 0].T)


def frequency_response(
    model: LinearModel, freq_hz: np.ndarray, paths: Sequence[str] | None = None
) -> pd.DataFrame:
    """Frequency responses from road displacement along ``paths`` (long format).

    Parameters
    ----------
    model : LinearModel
        From :func:`linearise` or :func:`continuous_passive`.
    freq_hz : array_like
        Frequencies in Hz, > 0 and below Nyquist for discrete models.
    paths : sequence of str, optional
        Names from :data:`PATHS` (default all).

    Returns
    -------
    pandas.DataFrame
        Columns ``controller, path, freq_hz, mag, mag_db, phase_deg``; ``mag`` in the SI units
        of :data:`PATH_UNITS` (per metre of road), ``mag_db = 20 log10(mag)``, phase in
        degrees, unwrapped along frequency.

    Raises
    ------
    LinearisationError
        Unknown path or frequencies out of range.
    """
    chosen = check_paths(paths)
    f = _check_freq(freq_hz, model.dt)
    h = complex_response(model, f)
    frames = []
    for path in chosen:
        resp = h[model.output_index(PATHS[path])]
        if path.endswith("_wk"):
            resp = resp * wk_response(f)
        mag = np.abs(resp)
        with np.errstate(divide="ignore"):
            mag_db = 20 * np.log10(mag)
        phase = np.degrees(np.unwrap(np.angle(resp)))
        frames.append(
            pd.DataFrame(
                {
                    "controller": model.name,
                    "path": path,
                    "freq_hz": f,
                    "mag": mag,
                    "mag_db": mag_db,
                    "phase_deg": phase,
                }
            )
        )
    return pd.concat(frames, ignore_index=True)


# ---------------------------------------------------------------------------------------------
# loop transfers and margins
