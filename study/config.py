"""Reading what users give: parameter sets or TOML override files, and gains files."""

from __future__ import annotations

import math
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from suspension_study.models import registry
from suspension_study.models.parameters import (
    LIMIT_NAMES,
    LIMIT_UNITS,
    PARAM_NAMES,
    PARAM_UNITS,
    PARAMETER_SETS,
    TYRES,
    ParameterError,
    PlantParams,
    get_params,
)
from suspension_study.models.sensors import IDEAL as IDEAL_SENSORS
from suspension_study.models.sensors import PRESETS as SENSOR_PRESETS
from suspension_study.models.sensors import SensorError, SensorSet, sensors_from_table
from suspension_study.study.errors import UserError


def _read_toml(path: Path, what: str) -> dict[str, Any]:
    if not path.is_file():
        raise UserError(f"{what}: file not found: {path}")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{what}: {path} is not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise UserError(f"{what}: {path} is not a text (UTF-8) TOML file") from None
    except OSError as exc:
        raise UserError(f"{what}: cannot read {path} ({exc.strerror})") from None


def load_params(spec: str) -> PlantParams:
    """A named parameter set, or a TOML file of overrides.

    The file may name its base set with ``base = "paper"`` (default ``paper``) and give
    values either at top level or in a ``[params]`` table, SI units, names as in
    :data:`models.parameters.PARAM_NAMES` and ``LIMIT_NAMES`` (``i_max``, ``rattle_space``),
    and the tyre contact law ``tyre = "unilateral"`` or ``"linear"``. An optional
    ``[provenance]`` table of
    name = "text" says where values come from (``study identify`` writes one).

    Raises
    ------
    UserError
        Unknown set or file, broken TOML, unknown parameter name, bad value.
    """
    if spec in PARAMETER_SETS:
        return get_params(spec)
    path = Path(spec)
    if path.suffix.lower() != ".toml":
        allowed = ", ".join(PARAMETER_SETS)
        raise UserError(
            f"params: unknown parameter set {spec!r} (allowed: {allowed} or a .toml file)"
        )
    data = _read_toml(path, "params")
    base_name = data.pop("base", "paper")
    if not isinstance(base_name, str) or base_name not in PARAMETER_SETS:
        allowed = ", ".join(PARAMETER_SETS)
        raise UserError(f"params.base: unknown parameter set {base_name!r} (allowed: {allowed})")
    table = data.pop("params", {})
    if not isinstance(table, dict):
        raise UserError("params.params: must be a table of name = value")
    provenance = data.pop("provenance", {})
    if not isinstance(provenance, dict):
        raise UserError('params.provenance: must be a table of name = "text"')
    for k, v in provenance.items():
        if k not in (*PARAM_NAMES, *LIMIT_NAMES, "tyre") or not isinstance(v, str):
            raise UserError(f'params.provenance.{k}: must be a plant parameter name = "text"')
    values = {**data, **table}
    tyre = values.pop("tyre", None)
    if tyre is not None and tyre not in TYRES:
        raise UserError(f"params.tyre: must be one of {', '.join(TYRES)}, got {tyre!r}")
    for k, v in values.items():
        if k not in PARAM_NAMES and k not in LIMIT_NAMES:
            allowed = ", ".join((*PARAM_NAMES, *LIMIT_NAMES))
            raise UserError(f"params.{k}: unknown plant parameter (allowed: {allowed})")
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise UserError(f"params.{k}: must be a finite number, got {v!r}")
    base = get_params(base_name)
    for k, v in values.items():
        _check_plausible(k, float(v), base)
    try:
        params = base.with_values(name=path.stem, **{k: float(v) for k, v in values.items()})
        if tyre is not None:
            params = params.with_values(tyre=tyre)
    except ParameterError as exc:
        raise UserError(f"params.{exc}") from None
    if provenance:
        params = replace(params, provenance={**params.provenance, **provenance})
    return params


#: An override may differ from its base set's value by at most this factor either way.
#: Outside it, the plant's time constants leave what float64 and an RK4 step of a
#: millisecond can represent (m_s = 1e-300 kg makes the stability check itself overflow);
#: no real quarter car differs from the paper's by a factor of a million.
PLAUSIBLE_FACTOR = 1e6


def _check_plausible(key: str, value: float, base: PlantParams) -> None:
    ref = float(getattr(base, key))
    if value == 0.0 or ref == 0.0:
        return  # zero is checked by the parameter set itself (beta may be 0)
    lo, hi = abs(ref) / PLAUSIBLE_FACTOR, abs(ref) * PLAUSIBLE_FACTOR
    if not lo <= abs(value) <= hi:
        unit = {**PARAM_UNITS, **LIMIT_UNITS}.get(key, "")
        raise UserError(
            f"params.{key}: {value:g} {unit} is outside the plausible range [{lo:.3g}, "
            f"{hi:.3g}] {unit} (1e-6 to 1e6 times the '{base.name}' value {ref:g})"
        )


def load_gains_file(path: str | Path | None) -> dict[str, dict[str, float]]:
    """Gains per controller from a gains TOML file (``[<controller>.gains]`` tables).

    Returns an empty mapping for ``None``. Values are checked against each controller when
    it is built.
    """
    if path is None:
        return {}
    data = _read_toml(Path(path), "gains")
    out: dict[str, dict[str, float]] = {}
    allowed = registry.all_names()
    for name, section in data.items():
        if name == "meta":
            continue
        if name not in allowed:
            raise UserError(
                f"gains.{name}: unknown controller section [{name}.gains] in {path} "
                f"(allowed: {', '.join(allowed)})"
            )
        if not isinstance(section, dict) or "gains" not in section:
            raise UserError(f"gains.{name}: expected a [{name}.gains] table")
        gains = section["gains"]
        if not isinstance(gains, dict):
            raise UserError(f"gains.{name}.gains: must be a table of gain = value")
        for k, v in gains.items():
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise UserError(f"gains.{name}.{k}: must be a finite number, got {v!r}")
        out[name] = {k: float(v) for k, v in gains.items()}
    return out


def gains_file_meta(path: str | Path | None) -> dict[str, Any]:
    """The ``[meta]`` table of a gains file (empty if none)."""
    if path is None:
        return {}
    meta = _read_toml(Path(path), "gains").get("meta", {})
    if not isinstance(meta, dict):
        raise UserError("gains.meta: must be a table")
    dt = meta.get("dt", 1.0)
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise UserError(f"gains.meta.dt: must be a number > 0 s, got {dt!r}")
    return dict(meta)


def load_sensors(spec: str | Path | SensorSet | None) -> SensorSet:
    """A sensor set from a preset name (``ideal``, ``default``), a TOML file or a set.

    The TOML file has one table per signal with any of the fields
    :data:`models.sensors.FIELDS`, e.g.::

        [body_acc]
        noise_rms = 0.05      # m/s^2
        delay = 2             # control periods

    A file may start from a preset with a top-level ``base = "default"`` (else ``ideal``).

    Raises
    ------
    SensorError
        Unknown preset, unreadable file, unknown signal or field, bad value.
    """
    if spec is None:
        return IDEAL_SENSORS
    if isinstance(spec, SensorSet):
        return spec
    text = str(spec)
    if text in SENSOR_PRESETS:
        return SENSOR_PRESETS[text]
    path = Path(text)
    if not path.is_file():
        raise SensorError(
            f"sensors: {text!r} is neither a preset ({', '.join(SENSOR_PRESETS)}) nor a TOML file"
        )
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SensorError(f"sensors: cannot read {text}: {exc}") from None
    return sensors_from_table(data, path.name)
