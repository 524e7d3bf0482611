"""One controller step exported as standalone C, checked against CasADi and timed.

The orchestration of ``study export`` on plain data: :class:`ExportSpec` in, the files in an
output folder and an :class:`ExportResult` out. The code generation, the recorded run, the
C test program and the timing are in :mod:`study.export.codegen`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from suspension_study.models import registry
from suspension_study.models.catalog import make_loop
from suspension_study.models.closed_loop import ClosedLoop
from suspension_study.models.controllers import ControllerError
from suspension_study.models.simulator import SimulationError
from suspension_study.study.config import gains_file_meta
from suspension_study.study.errors import RunFailed, UserError
from suspension_study.study.export import codegen as ex
from suspension_study.study.infra.output import OutputDir, write_json
from suspension_study.study.runs import RunSettings

#: Default length of the recorded run, control periods.
DEFAULT_STEPS = 2000


@dataclass(frozen=True)
class ExportSpec:
    """What to export and how to check it.

    Attributes
    ----------
    controller : str
        A controller of the registry with an export stem.
    steps : int
        Control periods of the recorded run on the sine road.
    compile : bool
        Compile, check and time the C code when a C compiler is found.
    compare : bool
        Also time the other exported controllers (the README's cost table).
    min_time : float
        Time spent timing each controller's step, s.
    gains_file : str or None
        The gains file the settings' gains came from (recorded; checked to hold the
        controller's table and to be tuned on the same parameter set).
    """

    controller: str
    steps: int = DEFAULT_STEPS
    compile: bool = True
    compare: bool = True
    min_time: float = 0.5
    gains_file: str | None = None

    @property
    def gains_source(self) -> str:
        """Where the gains come from, as the README says it."""
        return f"the gains of {self.gains_file}" if self.gains_file else "the nominal gains"


@dataclass(frozen=True, eq=False)
class ExportResult:
    """An exported controller.

    Attributes
    ----------
    folder : Path
        Where the files are.
    stem : str
        File stem of the C code (``<stem>.c``, ``<stem>.h``).
    rows : list of CostRow
        Cost of every exported controller (operation counts, ns per step), the exported
        one first in registry order.
    check : dict or None
        The C-against-CasADi check (None when not compiled).
    compiler : str or None
    cost : dict
        cost.json.
    """

    folder: Path
    stem: str
    rows: list[ex.CostRow]
    check: dict[str, Any] | None
    compiler: str | None
    cost: dict[str, Any] = field(repr=False)

    def to_pandas(self) -> pd.DataFrame:
        """The cost table: one row per controller (cost.json's ``cost``)."""
        return pd.DataFrame([r.as_dict() for r in self.rows])


def _check_gains_file(spec: ExportSpec, gains_all: dict, params_name: str) -> None:
    """Refuse a gains file without the controller's table or tuned on other parameters."""
    if spec.gains_file is None:
        return
    if spec.controller not in gains_all:
        have = ", ".join(sorted(gains_all)) or "none"
        raise UserError(
            f"gains: {spec.gains_file} has no [{spec.controller}.gains] table (it has: {have})"
        )
    tuned_on = gains_file_meta(spec.gains_file).get("params")
    if tuned_on is not None and str(tuned_on) != params_name:
        raise UserError(
            f"gains: {spec.gains_file} was tuned on parameter set {tuned_on!r}, "
            f"but --params is {params_name!r}"
        )


def _check(c_out: np.ndarray, rec: ex.Recording, exp, res: dict) -> dict[str, Any]:
    errs = ex.compare(c_out, rec.outputs, exp.output_names)
    worst = max(errs, key=lambda k: errs[k])
    check = {
        "steps": int(rec.y.shape[0]),
        "max_rel_err": errs[worst],
        "worst_signal": worst,
        "tolerance": ex.TOLERANCE,
        "passed": errs[worst] <= ex.TOLERANCE,
        "signals": len(errs),
        "bitwise_equal": sum(v == 0.0 for v in errs.values()),
        "test_program_max_rel_err": res.get("max_rel_err"),
        "per_signal": errs,
    }
    if not check["passed"]:
        raise RunFailed(
            f"check: C outputs deviate from the Python controller by "
            f"{errs[worst]:.3g} relative in {worst} (tolerance {ex.TOLERANCE:g})"
        )
    return check


def _bake(
    names: list[str], settings: RunSettings
) -> tuple[dict[str, ClosedLoop], dict[str, ex.ExportedController]]:
    """The closed loop and the gains-baked controller of each name.

    A bad gain is a :class:`UserError` naming its table.
    """
    loops, exported = {}, {}
    try:
        for name in names:
            loops[name] = make_loop(
                name, settings.params, settings.dt, settings.n_sub, settings.smooth
            )
            exported[name] = ex.bake(loops[name].controller, settings.gains.get(name))
    except ControllerError as exc:
        where = f"gains.{name}." if settings.gains.get(name) else ""
        raise UserError(f"{where}{exc}") from None
    return loops, exported


def _compile_and_time(
    spec: ExportSpec,
    folder: Path,
    exported: dict[str, ex.ExportedController],
    names: list[str],
    rec: ex.Recording,
    rows: dict[str, ex.CostRow],
    compiler: str,
) -> tuple[dict[str, Any], str]:
    """Compile and run the test program in ``folder``, and time the others' C.

    The test program's outputs are checked against the recorded run and its timings go in
    the exported controller's row; with ``spec.compare`` the other controllers' C is timed
    the same way. Returns the check and the compiler's warnings.
    """
    exp = exported[spec.controller]
    inputs, reference = folder / "inputs.csv", folder / "reference.csv"
    try:
        exe, warnings = ex.compile_test(folder, exp.stem, compiler)
        outputs = folder / "outputs.csv"
        res = ex.run_test(exe, inputs, outputs, reference, spec.min_time)
        c_out = ex.read_table(outputs)
    except RuntimeError as exc:
        raise RunFailed(str(exc)) from None
    finally:
        for f in (folder / f"test_{exp.stem}", folder / "outputs.csv"):
            f.unlink(missing_ok=True)
    check = _check(c_out, rec, exp, res)
    mine = rows[spec.controller]
    mine.ns_median, mine.ns_min = res.get("ns_per_step_median"), res.get("ns_per_step_min")
    mine.reps = res.get("timing_reps")
    if spec.compare:
        for name in names[1:]:
            try:
                t = ex.time_exported(exported[name], rec.y, rec.ref, compiler, spec.min_time)
            except RuntimeError as exc:
                raise RunFailed(str(exc)) from None
            rows[name].ns_median, rows[name].ns_min = t.ns_median, t.ns_min
            rows[name].reps = t.reps
    return check, warnings


def export_controller(
    spec: ExportSpec,
    out: str | Path,
    settings: RunSettings,
    *,
    force: bool = False,
    arguments: dict[str, Any] | None = None,
) -> ExportResult:
    """Export ``spec.controller`` into the folder ``out`` (new or empty; staged, then moved).

    Writes ``<stem>.c/.h``, ``test_<stem>.c``, inputs.csv, reference.csv, README.md,
    cost.json and manifest.json. With a C compiler (and ``spec.compile``) the test program is
    compiled and run: its outputs must equal the CasADi controller's to
    :data:`study.export.codegen.TOLERANCE` relative.

    Parameters
    ----------
    arguments : dict, optional
        The command-line arguments recorded in the manifest.

    Raises
    ------
    UserError
        Unknown controller, a gains file without its table, bad gains, ``out`` not empty.
    RunFailed
        The recorded run diverged, compiling or running the C failed, or the check failed.
    """
    ex.stem_of(spec.controller)
    params = settings.params
    _check_gains_file(spec, settings.gains, params.name)
    out = Path(out)
    od = OutputDir(out, command="export", force=force)  # checked before anything is built

    compared = registry.export_compared_names()
    names = [spec.controller, *(n for n in compared if n != spec.controller)]
    loops, exported = _bake(names, settings)
    exp = exported[spec.controller]
    gains = settings.gains.get(spec.controller)
    compiler = ex.find_compiler() if spec.compile else None

    with od:
        try:
            rec = ex.record(loops[spec.controller], params, gains, spec.steps, jit=settings.jit)
        except SimulationError as exc:
            raise RunFailed(f"{spec.controller} on the sine road: {exc}") from None
        folder = od.staging
        ex.generate_c(exp, folder)
        od.path(f"test_{exp.stem}.c").write_text(ex.test_program_text(exp))
        inputs, reference = od.path("inputs.csv"), od.path("reference.csv")
        ex.write_table(inputs, ex.input_names(), np.column_stack([rec.y, rec.ref]))
        ex.write_table(reference, exp.output_names, rec.outputs)

        rows = {
            name: ex.CostRow(
                name,
                ex.count_ops(e.function),
                ex.count_ops(e.graph_function),
                python_ns=ex.python_call_ns(e.function, e.controller.x0, rec.y[0], 0.0),
            )
            for name, e in exported.items()
        }
        check, warnings = None, ""
        if compiler:
            check, warnings = _compile_and_time(spec, folder, exported, names, rec, rows, compiler)
        ordered = [rows[n] for n in compared if n in rows] + [
            r for n, r in rows.items() if n not in compared
        ]
        readme = ex.readme_text(exp, params.name, spec.gains_source, ordered, check, compiler, rec)
        od.path("README.md").write_text(readme)
        cost = {
            "controller": spec.controller,
            "stem": exp.stem,
            "params": params.name,
            "gains_file": spec.gains_file,
            "gains": exp.gains,
            "sample_time_s": exp.controller.sample_time,
            "cse": exp.cse,
            "work_sizes": exp.work_sizes(),
            "inputs_used": exp.inputs_used,
            "recorded_run": {
                "road": rec.road,
                "steps": int(rec.y.shape[0]),
                "replay_vs_loop_max_rel": rec.replay_vs_loop,
            },
            "compiler": compiler,
            "cflags": list(ex.CFLAGS),
            "compiler_warnings": warnings,
            "check": check,
            "cost": [r.as_dict() for r in ordered],
        }
        write_json(od.path("cost.json"), cost)
        write_json(
            od.path("manifest.json"),
            od.manifest(
                "export",
                dict(arguments or {}),
                controller=spec.controller,
                gains=exp.gains,
                settings=settings.describe(),
            ),
        )
    return ExportResult(out, exp.stem, ordered, check, compiler, cost)
