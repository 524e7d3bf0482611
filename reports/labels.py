"""Names and units for the report's axes, legends and tables (never code identifiers).

One table, :data:`LABELS`: metric or column identifier -> (readable name, SI unit). The
figures and tables call :func:`axis_label` ("ISO 2631 weighted RMS acc. [m/s²]") and
:func:`label` (the name alone); an identifier missing from the table is shown as it is.
"""

from __future__ import annotations

#: Identifier -> (name, SI unit; "" or "1" for dimensionless).
LABELS: dict[str, tuple[str, str]] = {
    "rms_body_acc": ("RMS body acc.", "m/s²"),
    "peak_body_acc": ("peak body acc.", "m/s²"),
    "peak_body_disp": ("peak body disp.", "m"),
    "rms_susp_defl": ("RMS susp. travel", "m"),
    "peak_susp_defl": ("peak susp. travel", "m"),
    "rms_tyre_defl": ("RMS tyre defl.", "m"),
    "peak_tyre_defl": ("peak tyre defl.", "m"),
    "lift_off_ratio": ("tyre unloading / static load (>= 1: lift-off)", "1"),
    "lift_off_time": ("time off the road", "s"),
    "peak_tyre_compression_ratio": ("peak tyre compression / static load", "1"),
    "rms_dyn_tyre_load_ratio": ("RMS dyn. tyre load / static", "1"),
    "rattle_space_use": ("rattle-space use", "1"),
    "final_body_offset": ("body offset from the road at the end", "m"),
    "mean_mech_power": ("mean actuator mech. power", "W"),
    "mean_positive_mech_power": ("mean positive mech. power", "W"),
    "mean_hydraulic_power_above_idle": ("hydraulic power above idle", "W"),
    "comfort": ("comfort", "m/s²"),
    "rms_force": ("RMS actuator force", "N"),
    "peak_force": ("peak actuator force", "N"),
    "iso2631_awk": ("ISO 2631 weighted RMS acc.", "m/s²"),
    "vdv": ("vibration dose value", "m/s^1.75"),
    "max_valve_current": ("max valve current", "A"),
    "max_pressure_ratio": ("max |p_L| / P_s", "1"),
    "mean_hydraulic_power": ("mean hydraulic power", "W"),
    "peak_hydraulic_power": ("peak hydraulic power", "W"),
    "energy_per_km": ("energy per km", "J/km"),
    "cost": ("tuning cost (passive = 1)", "1"),
    "m_s": ("sprung mass m_s", "kg"),
    "m_u": ("unsprung mass m_u", "kg"),
    "k_s": ("suspension stiffness k_s", "N/m"),
    "k_t": ("tyre stiffness k_t", "N/m"),
    "b_s": ("suspension damping b_s", "N s/m"),
    "P_s": ("supply pressure P_s", "Pa"),
    "tau": ("valve time constant τ", "s"),
    "alpha": ("hydraulic α", "N/m^5"),
    "beta": ("hydraulic β", "1/s"),
    "gamma": ("flow coefficient γ", "N/(m^2.5 kg^0.5)"),
    "A": ("piston area A", "m²"),
    "k_v": ("valve gain k_v", "m/A"),
    "i_max": ("valve current limit i_max", "A"),
    "zs": ("body displacement", "m"),
    "zs_ddot": ("body acceleration", "m/s²"),
    "susp_defl": ("suspension travel", "m"),
    "tyre_defl": ("tyre deflection", "m"),
    "force": ("actuator force", "N"),
    "m_est": ("estimated mass m'", "kg"),
    "p_L": ("load pressure p_L", "Pa"),
    "i_v": ("valve current", "A"),
}


def _unit(unit: str) -> str:
    return unit.replace("^2", "²").replace("^3", "³")


def label(name: str) -> str:
    """Readable name of ``name`` (the identifier itself if unknown)."""
    return LABELS.get(name, (name, ""))[0]


def unit_of(name: str, default: str = "") -> str:
    """SI unit of ``name`` ('' when dimensionless or unknown)."""
    unit = LABELS.get(name, ("", default))[1] or default
    return "" if unit == "1" else _unit(unit)


def axis_label(name: str, unit: str = "") -> str:
    """``name [unit]`` for an axis; ``unit`` overrides the table's when given."""
    u = _unit(unit) if unit and unit != "1" else unit_of(name)
    return f"{label(name)} [{u}]" if u else label(name)
