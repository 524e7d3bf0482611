"""Reading a measured record (CSV or Parquet) for ``study identify``, with its checks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from suspension_study.optimizers.identify import FIT_SIGNALS, MAX_RECORD_SAMPLES, Record
from suspension_study.study.errors import UserError

#: Columns every record needs: time (s), road displacement (m), valve current (A).
REQUIRED_COLUMNS: tuple[str, ...] = ("t", "zr", "i_v")
#: Relative tolerance on the sample spacing of the time column.
SPACING_RTOL = 1e-6


def _read(path: Path) -> pd.DataFrame:
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise UserError(f"data: {path} must be a .csv or .parquet file")
    if not path.is_file():
        raise UserError(f"data: file not found: {path}")
    try:
        if suffix == ".csv":  # read no further than the limit
            df = pd.read_csv(path, nrows=MAX_RECORD_SAMPLES + 1)
            size = f"more than {MAX_RECORD_SAMPLES}" if len(df) > MAX_RECORD_SAMPLES else ""
        else:
            import pyarrow.parquet as pq

            rows = pq.ParquetFile(path).metadata.num_rows
            size = str(rows) if rows > MAX_RECORD_SAMPLES else ""
            df = None if size else pd.read_parquet(path)
    except (OSError, ValueError, pd.errors.ParserError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"data: cannot read {path} ({first})") from None
    if size or df is None:
        raise UserError(
            f"data: {path} has {size} samples; identify fits at most {MAX_RECORD_SAMPLES} "
            "(memory and time grow with the record): fit a part of it, or resample it"
        )
    return df


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    col = df[name]
    if not pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
        raise UserError(f"data: column {name} is not numeric (dtype {col.dtype})")
    values = col.to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise UserError(
            f"data: column {name} has a NaN or infinite value at row {int(bad[0])} "
            f"({bad.size} in all)"
        )
    return values


def load_record(path: str | Path, signals: tuple[str, ...] | None = None) -> Record:
    """Read and check a record: columns ``t``, ``zr``, ``i_v`` and the fitted signals.

    Parameters
    ----------
    path : str or Path
        CSV or Parquet file with the columns of ``study simulate``'s timeseries (SI units).
    signals : tuple of str, optional
        Signals to fit; default every column among :data:`FIT_SIGNALS` in the file.

    Raises
    ------
    UserError
        Unreadable file, missing or non-numeric column, NaN, non-increasing or non-uniform
        time (message names the column).
    """
    path = Path(path)
    df = _read(path)
    for name in REQUIRED_COLUMNS:
        if name not in df.columns:
            raise UserError(
                f"data: missing column {name} (a record needs {', '.join(REQUIRED_COLUMNS)} "
                f"and at least one of {', '.join(FIT_SIGNALS)})"
            )
    if signals is None:
        signals = tuple(s for s in FIT_SIGNALS if s in df.columns)
        if not signals:
            raise UserError(
                f"data: {path.name} has none of the fittable columns ({', '.join(FIT_SIGNALS)})"
            )
    for s in signals:
        if s not in FIT_SIGNALS:
            raise UserError(f"signals: unknown signal {s!r} (allowed: {', '.join(FIT_SIGNALS)})")
        if s not in df.columns:
            raise UserError(f"signals: {s} is not a column of {path.name}")
    if len(df) < 3:
        raise UserError(f"data: {path.name} has {len(df)} rows; a record needs many more")
    t = _column(df, "t")
    dt = np.diff(t)
    nonincr = np.flatnonzero(dt <= 0)
    if nonincr.size:
        k = int(nonincr[0]) + 1
        raise UserError(f"data: column t is not increasing at row {k} (t = {t[k]:.9g} s)")
    spacing = (t[-1] - t[0]) / (t.size - 1)
    dev = np.abs(dt - spacing)
    if dev.max() > SPACING_RTOL * spacing:
        k = int(np.argmax(dev)) + 1
        raise UserError(
            f"data: column t is not uniformly spaced (step {dt[k - 1]:.9g} s at row {k}, "
            f"mean step {spacing:.9g} s)"
        )
    return Record(
        t=t,
        z_r=_column(df, "zr"),
        i_v=_column(df, "i_v"),
        signals={s: _column(df, s) for s in signals},
        name=path.stem,
    )
