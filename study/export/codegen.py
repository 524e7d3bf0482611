"""Export one controller step as standalone C code and measure what it costs.

The pure part of ``study export`` (no argparse): bake the gains into the controller step,
generate C with CasADi's :class:`casadi.CodeGenerator`, add a convenience wrapper with static
work arrays, write a C test program, record an input sequence, compile and run the test
program, compare against the Python/CasADi controller, count the operations of the
expression graph, and write the README.

The exported step is

    int <stem>_step(const double xc[NXC], const double y[NY], double ref,
                    double xc_next[NXC], double *i_v, double aux[NAUX]);

with the gains of the run as constants, the measurements ``y`` in the order
:data:`models.controllers.MEAS_NAMES` (SI units, physical, not the scaled plant states), the
controller state ``xc`` (initial value ``<stem>_x0``) and the outputs of
:class:`models.controllers.Controller` ``step``. Nothing is allocated in the step; the
generated code needs only ``<math.h>``.

Operation counts come from the instructions of the exported SX Function: ``+ - * /`` (with
negation, ``sq`` = x*x and ``twice`` = x+x) count 1 each, min/max and transcendental
functions are counted separately. By default the exported graph goes through CasADi's
common-subexpression elimination (:func:`casadi.cse`), which performs the very same
floating-point operations on the same operands, only once: the results are bit-for-bit
those of the Python controller (checked by the test program).
"""

from __future__ import annotations

import os
import re
import shutil
import string
import subprocess
import tempfile
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from suspension_study.models import registry
from suspension_study.models.closed_loop import OUTPUT_UNITS, ClosedLoop
from suspension_study.models.controllers import MEAS_NAMES, Controller
from suspension_study.models.parameters import PlantParams
from suspension_study.models.roads import make_road
from suspension_study.models.simulator import SimResult, simulate
from suspension_study.study.errors import UserError

#: Template of the C test program (``$stem``, ``$macro``, ``$out_names`` filled in).
TEST_PROGRAM = "test_program.c"

#: Largest relative deviation of the C outputs from the Python/CasADi controller allowed.
TOLERANCE = 1e-12

#: Smallest denominator of the relative deviation (a signal that is exactly zero must stay so).
TINY = 1e-300

#: Compiler flags of the test program. ``-ffp-contract=off``: no fused multiply-add, so that
#: the C code rounds exactly like CasADi's virtual machine.
CFLAGS: tuple[str, ...] = ("-O2", "-std=c99", "-ffp-contract=off", "-Wall")

#: Short descriptions of the measurements (units from ``OUTPUT_UNITS``).
MEAS_DESCRIPTIONS: dict[str, str] = {
    "zs": "sprung-mass (body) displacement",
    "zs_dot": "body velocity",
    "zu": "unsprung-mass (wheel) displacement",
    "zu_dot": "wheel velocity",
    "zs_ddot": "body acceleration",
    "zu_ddot": "wheel acceleration",
    "force": "actuator force f_a = A*p_L",
    "p_L": "actuator load pressure (physical, not scaled)",
    "x_v": "servo-valve spool position (physical, not scaled)",
    "z_r": "road displacement under the tyre",
}

AUX_DESCRIPTIONS: dict[str, str] = {
    "force_cmd": "force command after saturation to +-f_max",
    "f_outer": "AF1 outer-loop force",
    "m_est": "AF2 estimated mass m'",
    "q_est": "AFC disturbance estimate Q' = f_a - m'*zs_ddot",
}

_ADD = ("OP_ADD", "OP_SUB", "OP_NEG", "OP_TWICE")
_MUL = ("OP_MUL", "OP_SQ")
_DIV = ("OP_DIV", "OP_INV")
_MINMAX = (
    "OP_FMIN",
    "OP_FMAX",
    "OP_FABS",
    "OP_SIGN",
    "OP_COPYSIGN",
    "OP_FLOOR",
    "OP_CEIL",
    "OP_LT",
    "OP_LE",
    "OP_EQ",
    "OP_NE",
    "OP_NOT",
    "OP_AND",
    "OP_OR",
    "OP_IF_ELSE_ZERO",
)
_NOT_COUNTED = ("OP_INPUT", "OP_OUTPUT", "OP_CONST", "OP_PARAMETER")
_OP_NAMES: dict[int, str] = {
    getattr(ca, k): k for k in dir(ca) if k.startswith("OP_") and isinstance(getattr(ca, k), int)
}


def stem_of(name: str) -> str:
    """File stem of the exported code of controller ``name``.

    Raises
    ------
    UserError
        For ``passive`` (nothing to export) or an unknown name.
    """
    stems = registry.export_stems()
    allowed = ", ".join(stems)
    if name in registry.all_names() and name not in stems:
        raise UserError(f"controller: {name!r} has no controller to export (allowed: {allowed})")
    if name not in stems:
        raise UserError(f"controller: unknown controller {name!r} (allowed: {allowed})")
    return stems[name]


# --------------------------------------------------------------------------- operation count


@dataclass(frozen=True)
class OpCount:
    """Floating-point operations of one call of an SX Function.

    Attributes
    ----------
    add, mul, div : int
        Additions/subtractions (with negation and ``twice``), multiplications (with ``sq``),
        divisions.
    minmax : int
        ``fmin``/``fmax`` and other comparisons/branch-free selections.
    transcendental : dict
        Calls of ``exp``, ``sqrt``, ``tanh``, ``pow``, ... by function name.
    other : dict
        Any other operation, by CasADi op name (counted 1 each in ``total``).
    n_instructions : int
        All instructions, inputs, outputs and constants included.
    """

    add: int
    mul: int
    div: int
    minmax: int
    transcendental: dict[str, int]
    other: dict[str, int]
    n_instructions: int

    @property
    def flops(self) -> int:
        """``+ - * /`` operations."""
        return self.add + self.mul + self.div

    @property
    def n_transcendental(self) -> int:
        """Calls of transcendental functions."""
        return sum(self.transcendental.values())

    @property
    def total(self) -> int:
        """Every floating-point operation, each counted 1."""
        return self.flops + self.minmax + self.n_transcendental + sum(self.other.values())

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {
            "flops": self.flops,
            "add": self.add,
            "mul": self.mul,
            "div": self.div,
            "minmax": self.minmax,
            "transcendental": dict(self.transcendental),
            "n_transcendental": self.n_transcendental,
            "other": dict(self.other),
            "total": self.total,
            "n_instructions": self.n_instructions,
        }


def count_ops(fun: ca.Function) -> OpCount:
    """Count the operations of an SX Function from its instruction list (see :class:`OpCount`)."""
    if not fun.is_a("SXFunction"):
        raise TypeError(f"count_ops: needs an SX Function, got {fun.class_name()}")
    ops = Counter(
        _OP_NAMES.get(fun.instruction_id(k), str(fun.instruction_id(k)))
        for k in range(fun.n_instructions())
    )
    add = sum(ops.pop(k, 0) for k in _ADD)
    mul = sum(ops.pop(k, 0) for k in _MUL)
    div = sum(ops.pop(k, 0) for k in _DIV)
    minmax = sum(ops.pop(k, 0) for k in _MINMAX)
    for k in _NOT_COUNTED:
        ops.pop(k, None)
    trans_names = (
        "EXP", "EXPM1", "LOG", "LOG1P", "SQRT", "POW", "CONSTPOW", "SIN", "COS", "TAN",
        "ASIN", "ACOS", "ATAN", "ATAN2", "SINH", "COSH", "TANH", "ASINH", "ACOSH", "ATANH",
        "ERF", "ERFINV", "HYPOT", "FMOD", "REMAINDER",
    )  # fmt: skip
    trans = {k[3:].lower(): ops.pop(k) for k in sorted(ops) if k[3:] in trans_names}
    other = {k[3:].lower() if k.startswith("OP_") else k: v for k, v in sorted(ops.items())}
    return OpCount(add, mul, div, minmax, trans, other, int(fun.n_instructions()))


# --------------------------------------------------------------------------- baked controller


@dataclass(frozen=True, eq=False)
class ExportedController:
    """A controller step with its gains baked in: ``(xc, y, ref) -> (xc_next, u, aux)``.

    Attributes
    ----------
    controller : Controller
    stem : str
        File stem of the C code (``<stem>.c``, ``<stem>_step``).
    gains : dict
        The baked gains by name (controller units).
    function : casadi.Function
        The exported SX Function (after common-subexpression elimination if ``cse``).
    graph_function : casadi.Function
        The same without elimination: the expression graph the Python controller evaluates.
    cse : bool
    inputs_used : dict
        For every measurement name (and ``ref``): whether the step depends on it.
    """

    controller: Controller
    stem: str
    gains: dict[str, float]
    function: ca.Function
    graph_function: ca.Function
    cse: bool
    inputs_used: dict[str, bool] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Controller name."""
        return self.controller.name

    @property
    def nxc(self) -> int:
        """Number of controller states."""
        return self.controller.nxc

    @property
    def ny(self) -> int:
        """Number of measurements."""
        return len(MEAS_NAMES)

    @property
    def aux_names(self) -> tuple[str, ...]:
        """Names of the auxiliary outputs."""
        return ("force_cmd", *self.controller.extra_names)

    @property
    def naux(self) -> int:
        """Number of auxiliary outputs."""
        return len(self.aux_names)

    @property
    def output_names(self) -> tuple[str, ...]:
        """Names of the columns of an output table: xc_next, u, aux."""
        return (
            *(f"xc_next.{n}" for n in self.controller.state_names),
            "u.i_v",
            *(f"aux.{n}" for n in self.aux_names),
        )

    @property
    def macro(self) -> str:
        """Prefix of the C macros (upper-case stem)."""
        return self.stem.upper()

    def work_sizes(self) -> dict[str, int]:
        """CasADi work sizes of the exported Function (elements)."""
        f = self.function
        return {
            "sz_arg": int(f.sz_arg()),
            "sz_res": int(f.sz_res()),
            "sz_iw": int(f.sz_iw()),
            "sz_w": int(f.sz_w()),
        }


def bake(controller: Controller, gains: dict[str, float] | None = None, cse: bool = True):
    """The step of ``controller`` with ``gains`` (defaults updated by it) as constants.

    Parameters
    ----------
    controller : Controller
        Any controller with a step (not the passive suspension).
    gains : dict, optional
        Gain values by name (controller units); unknown names raise ``ControllerError``.
    cse : bool
        Eliminate common subexpressions (same operations, evaluated once).

    Returns
    -------
    ExportedController
    """
    if controller.step is None:
        raise UserError(f"controller: {controller.name!r} has no controller step to export")
    g = controller.gain_vector(gains)
    xc = ca.SX.sym("xc", controller.nxc)
    y = ca.SX.sym("y", len(MEAS_NAMES))
    ref = ca.SX.sym("ref")
    outs = list(controller.step(xc, y, ref, ca.DM(g)))
    stem = registry.export_stems().get(
        controller.name, controller.name.replace("-", "_") + "_controller"
    )
    names = (["xc", "y", "ref"], ["xc_next", "u", "aux"])
    graph_fun = ca.Function(f"{stem}_eval", [xc, y, ref], outs, *names)
    fun = ca.Function(f"{stem}_eval", [xc, y, ref], ca.cse(outs), *names) if cse else graph_fun
    allout = ca.vertcat(*outs)
    used = {n: bool(ca.depends_on(allout, y[i])) for i, n in enumerate(MEAS_NAMES)}
    used["ref"] = bool(ca.depends_on(allout, ref))
    return ExportedController(
        controller=controller,
        stem=stem,
        gains=dict(zip(controller.gain_names, map(float, g), strict=True)),
        function=fun,
        graph_function=graph_fun,
        cse=cse,
        inputs_used=used,
    )


# --------------------------------------------------------------------------- C code


def _c_double(v: float) -> str:
    return repr(float(v)) if np.isfinite(v) else ("NAN" if np.isnan(v) else "INFINITY")


def _c_array(values: Sequence[float], per_line: int = 4) -> str:
    items = [_c_double(v) for v in values]
    lines = [", ".join(items[i : i + per_line]) for i in range(0, len(items), per_line)]
    return "{\n  " + ",\n  ".join(lines) + "\n}"


def _state_unit(name: str) -> str:
    if name == "e_prev":
        return "m"
    if name.startswith(("af1_", "af2_")) or name in ("a_prev_n", "q_pi"):
        return "1 (normalised)"
    return "-"


def _ref_text(exp: ExportedController) -> tuple[str, str]:
    """Unit and meaning of ``ref``."""
    if exp.name == "force-tracking":
        return "N", "force command"
    if exp.inputs_used.get("ref"):
        return "m", "body displacement reference of AF1 (0 for ride comfort)"
    return "m", "not used by this controller (pass 0)"


def _header_extra(exp: ExportedController) -> str:
    m, s = exp.macro, exp.stem
    ts = exp.controller.sample_time
    ref_unit, ref_meaning = _ref_text(exp)
    lines = [
        f"/* ---- {exp.name} controller step, written by `study export` ---- */",
        "",
        f"#define {m}_NXC {exp.nxc}  /* controller states */",
        f"#define {m}_NY {exp.ny}  /* measurements */",
        f"#define {m}_NAUX {exp.naux}  /* auxiliary outputs */",
        f"#define {m}_TS {_c_double(ts)}  /* control period, s (call the step at 1/TS Hz) */",
        "",
        "/* Measurements y (SI units, at the sample instant t_k):",
    ]
    for i, n in enumerate(MEAS_NAMES):
        unit = OUTPUT_UNITS.get(n, OUTPUT_UNITS.get(n.replace("_", ""), "-"))
        used = "" if exp.inputs_used.get(n) else " (not used)"
        lines.append(f" *   y[{i}] {n} [{unit}]: {MEAS_DESCRIPTIONS.get(n, n)}{used}")
    lines.append(f" * ref [{ref_unit}]: {ref_meaning}")
    lines.append(" * Outputs: i_v [A] valve current, hold until the next call; aux:")
    for i, n in enumerate(exp.aux_names):
        lines.append(
            f" *   aux[{i}] {n} [{OUTPUT_UNITS.get(n, '-')}]: {AUX_DESCRIPTIONS.get(n, n)}"
        )
    lines.append(" * Controller state xc (start from <stem>_x0):")
    for i, n in enumerate(exp.controller.state_names):
        lines.append(f" *   xc[{i}] {n} [{_state_unit(n)}]")
    lines.append(" */")
    lines += [
        "",
        "/* Initial controller state. */",
        f"extern const double {s}_x0[{m}_NXC];",
        "",
        "/* One control step with the baked gains. Static work arrays: not re-entrant, call",
        " * from one thread (one controller instance) only. xc_next may alias xc (the step",
        " * copies xc first). No dynamic allocation. Returns 0 on success. */",
        f"int {s}_step(const double xc[{m}_NXC], const double y[{m}_NY], double ref,",
        f"    double xc_next[{m}_NXC], double *i_v, double aux[{m}_NAUX]);",
        "",
    ]
    return "\n".join(lines).replace("<stem>", s)


def _wrapper_source(exp: ExportedController) -> str:
    m, s = exp.macro, exp.stem
    e = f"{s}_eval"
    gains = "\n".join(f" *   {k} = {_c_double(v)}" for k, v in exp.gains.items())
    return f"""
/* ---- convenience wrapper, written by `study export` ---- */
#include "{s}.h"

/* Baked gains ({exp.name}):
{gains}
 */

const double {s}_x0[{m}_NXC] = {_c_array(exp.controller.x0)};

static casadi_real {s}_xc_in[{m}_NXC];
static casadi_int {s}_iw[{e}_SZ_IW > 0 ? {e}_SZ_IW : 1];
static casadi_real {s}_w[{e}_SZ_W > 0 ? {e}_SZ_W : 1];

int {s}_step(const double xc[{m}_NXC], const double y[{m}_NY], double ref,
    double xc_next[{m}_NXC], double *i_v, double aux[{m}_NAUX]) {{
  const casadi_real *arg[{e}_SZ_ARG];
  casadi_real *res[{e}_SZ_RES];
  int i;
  for (i = 0; i < {m}_NXC; ++i) {s}_xc_in[i] = xc[i];
  for (i = 0; i < {e}_SZ_ARG; ++i) arg[i] = 0;
  for (i = 0; i < {e}_SZ_RES; ++i) res[i] = 0;
  arg[0] = {s}_xc_in;
  arg[1] = y;
  arg[2] = &ref;
  res[0] = xc_next;
  res[1] = i_v;
  res[2] = aux;
  return {e}(arg, res, {s}_iw, {s}_w, 0);
}}
"""


_FORBIDDEN = re.compile(r"\b(malloc|calloc|realloc|free|alloca)\s*\(")


def check_self_contained(c_text: str, h_text: str) -> None:
    """Raise ``RuntimeError`` if the code allocates memory or includes a non-standard header."""
    for text, what in ((c_text, ".c"), (h_text, ".h")):
        m = _FORBIDDEN.search(text)
        if m:
            raise RuntimeError(f"generated {what} calls {m.group(1)}()")
        for inc in re.findall(r'#include\s*[<"]([^>"]+)[>"]', text):
            if inc not in ("math.h", "string.h") and not inc.endswith("_controller.h"):
                raise RuntimeError(f"generated {what} includes {inc}")


def generate_c(exp: ExportedController, folder: Path, avoid_stack: bool = True) -> list[Path]:
    """Write ``<stem>.c`` and ``<stem>.h`` into ``folder``.

    Parameters
    ----------
    exp : ExportedController
    folder : Path
        Existing folder.
    avoid_stack : bool
        CasADi option: keep the intermediate values in the caller's work array ``w`` (here
        a static array of ``sz_w`` doubles) instead of local variables on the stack.

    Returns
    -------
    list of Path
        The C source and the header.
    """
    opts = {
        "with_header": True,
        "with_mem": False,
        "main": False,
        "mex": False,
        "cpp": False,
        "verbose": True,
        "casadi_real": "double",
        "casadi_int": "int",
        "avoid_stack": bool(avoid_stack),
    }
    with tempfile.TemporaryDirectory(prefix="study-export-") as tmp:
        cg = ca.CodeGenerator(exp.stem, opts)
        cg.add(exp.function)
        cg.generate(tmp + os.sep)
        c_text = Path(tmp, exp.stem + ".c").read_text()
        h_text = Path(tmp, exp.stem + ".h").read_text()
    guard = f"{exp.macro}_H"
    close = h_text.rfind("#ifdef __cplusplus")
    h_text = (
        f"#ifndef {guard}\n#define {guard}\n\n"
        + h_text[:close]
        + _header_extra(exp)
        + h_text[close:]
        + f"\n#endif /* {guard} */\n"
    )
    c_text = c_text + _wrapper_source(exp)
    check_self_contained(c_text, h_text)
    c_path, h_path = folder / f"{exp.stem}.c", folder / f"{exp.stem}.h"
    c_path.write_text(c_text)
    h_path.write_text(h_text)
    return [c_path, h_path]


def test_program_text(exp: ExportedController) -> str:
    """C source of ``test_<stem>.c``: replay an input table, check, time (median ns/step).

    The program is the template ``test_program.c`` (next to this module) with the
    controller's stem, macro prefix and output names filled in.
    """
    names = ",\n  ".join(f'"{n}"' for n in exp.output_names)
    template = string.Template((Path(__file__).parent / TEST_PROGRAM).read_text())
    return template.substitute(stem=exp.stem, macro=exp.macro, out_names=names)


# --------------------------------------------------------------------------- recorded run


@dataclass(frozen=True)
class Recording:
    """A recorded controller input sequence and the Python/CasADi controller's outputs.

    Attributes
    ----------
    y : numpy.ndarray
        N x NY measurements (:data:`MEAS_NAMES`, SI units).
    ref : numpy.ndarray
        N references.
    outputs : numpy.ndarray
        N x (NXC + 1 + NAUX): xc_next, u, aux of the Python controller replayed over ``y``.
    sim : SimResult
        The closed-loop simulation the measurements come from.
    road : str
        Road description.
    replay_vs_loop : float
        Largest relative deviation of the replayed ``u`` and controller states from the
        closed-loop simulation's (a consistency check, not the export check).
    """

    y: np.ndarray
    ref: np.ndarray
    outputs: np.ndarray
    sim: SimResult
    road: str
    replay_vs_loop: float


def measurements(sim: SimResult) -> np.ndarray:
    """The N x NY measurement sequence (:data:`MEAS_NAMES`) of a simulation result."""
    cols = [sim["zr" if n == "z_r" else n] for n in MEAS_NAMES]
    return np.column_stack(cols)


def replay(controller: Controller, gains: dict[str, float] | None, y: np.ndarray, ref):
    """Run the Python/CasADi controller step alone over a measurement sequence.

    Parameters
    ----------
    controller : Controller
    gains : dict, optional
    y : numpy.ndarray
        N x NY measurements.
    ref : float or numpy.ndarray
        Reference per step.

    Returns
    -------
    numpy.ndarray
        N x (NXC + 1 + NAUX) outputs xc_next, u, aux of every step, from ``controller.x0``.
    """
    n = y.shape[0]
    refs = np.broadcast_to(np.asarray(ref, dtype=float), (n,))
    g = controller.gain_vector(gains)
    roll = controller.step.mapaccum("replay", n)
    xs, us, auxs = roll(controller.x0, y.T, refs[None, :], g)
    return np.vstack([np.array(xs), np.array(us), np.array(auxs)]).T


def record(
    loop: ClosedLoop,
    params: PlantParams,
    gains: dict[str, float] | None,
    steps: int,
    jit: bool = False,
    ref: float = 0.0,
) -> Recording:
    """Simulate ``loop`` on the sine road for ``steps`` control periods and replay its controller.

    The road is the default sine (5 cm, 3 Hz, from t = 0). Raises
    :class:`models.simulator.SimulationError` if the run diverges.
    """
    dt = loop.sample_time
    road = make_road("sine", steps * dt, dt)
    sim = simulate(loop, road, params, gains, ref=ref, jit=jit)
    y = measurements(sim)
    refs = np.full(y.shape[0], float(ref))
    out = replay(loop.controller, gains, y, refs)
    nxp, nxc = loop.plant.nx, loop.controller.nxc
    loop_vals = np.vstack([sim.states[nxp:, 1:], sim["i_v"][None, :]])
    mine = out[:, : nxc + 1].T
    scale = np.maximum(np.max(np.abs(loop_vals), axis=1), TINY)
    dev = float(np.max(np.max(np.abs(mine - loop_vals), axis=1) / scale))
    desc = f"sine {road.settings.get('amplitude', 0.05)} m, {road.settings.get('frequency', 3)} Hz"
    return Recording(y, refs, out, sim, desc, dev)


def write_table(path: Path, names: Sequence[str], data: np.ndarray) -> None:
    """Write a numeric table (comment header of names, ``%.17g``, commas)."""
    with path.open("w") as fh:
        fh.write("# " + ",".join(names) + "\n")
        np.savetxt(fh, np.atleast_2d(data), fmt="%.17g", delimiter=",")


def read_table(path: Path) -> np.ndarray:
    """Read a table written by :func:`write_table` or the test program."""
    return np.atleast_2d(np.loadtxt(path, delimiter=",", comments="#", ndmin=2))


def input_names() -> tuple[str, ...]:
    """Column names of ``inputs.csv``."""
    return (*MEAS_NAMES, "ref")


# --------------------------------------------------------------------------- compile and run


def find_compiler() -> str | None:
    """The C compiler: ``$CC`` if set and found, else gcc, cc or clang on the PATH."""
    cands = [os.environ["CC"]] if os.environ.get("CC") else []
    for c in (*cands, "gcc", "cc", "clang"):
        path = shutil.which(c)
        if path:
            return path
    return None


def compile_test(
    folder: Path, stem: str, compiler: str, flags: Sequence[str] = CFLAGS
) -> tuple[Path, str]:
    """Compile ``test_<stem>.c`` with ``<stem>.c`` in ``folder``; returns (executable, warnings).

    Raises
    ------
    RuntimeError
        If the compiler fails (message: first lines of its output).
    """
    folder = Path(folder).resolve()
    exe = folder / f"test_{stem}"
    cmd = [compiler, *flags, "-o", str(exe), f"test_{stem}.c", f"{stem}.c", "-lm"]
    proc = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        msg = " ".join((proc.stderr or proc.stdout).strip().splitlines()[:3])
        raise RuntimeError(f"compiling {stem} failed: {msg}")
    return exe, proc.stderr.strip()


def run_test(
    exe: Path,
    inputs: Path,
    outputs: Path | None = None,
    reference: Path | None = None,
    min_time: float = 0.5,
) -> dict[str, Any]:
    """Run the test program; returns its ``key value`` lines (numbers converted).

    Raises
    ------
    RuntimeError
        If it exits with 2 or another unexpected code (exit 1, check failed, is returned as
        ``check = 'FAIL'``).
    """
    cmd = [
        str(exe),
        str(inputs),
        str(outputs) if outputs else "-",
        str(reference) if reference else "-",
        repr(float(min_time)),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode not in (0, 1):
        msg = " ".join(proc.stderr.strip().splitlines()[:2])
        raise RuntimeError(f"{exe.name} exited with {proc.returncode}: {msg}")
    res: dict[str, Any] = {}
    for ln in proc.stdout.splitlines():
        key, _, val = ln.partition(" ")
        try:
            res[key] = int(val) if val.strip().lstrip("-").isdigit() else float(val)
        except ValueError:
            res[key] = val.strip()
    return res


def compare(c_out: np.ndarray, py_out: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    """Relative deviation per signal: ``max|c - py| / max(max|py|, TINY)`` over the run."""
    if c_out.shape != py_out.shape:
        raise RuntimeError(f"C outputs have shape {c_out.shape}, expected {py_out.shape}")
    diff = np.max(np.abs(c_out - py_out), axis=0)
    diff = np.where(np.isnan(diff), np.inf, diff)
    scale = np.maximum(np.max(np.abs(py_out), axis=0), TINY)
    return dict(zip(names, map(float, diff / scale), strict=True))


def python_call_ns(fun: ca.Function, xc: np.ndarray, y: np.ndarray, ref: float, n: int = 2000):
    """Median time of one Python-level call of a CasADi Function ``fun(xc, y, ref)``, ns."""
    samples = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fun(xc, y, ref)
        samples[k] = time.perf_counter_ns() - t0
    return float(np.median(samples))


@dataclass
class CostRow:
    """Cost of one control step of one controller.

    Attributes
    ----------
    controller : str
    ops : OpCount
        Exported function.
    graph_ops : OpCount
        The Python controller's graph (no elimination of common subexpressions).
    ns_median, ns_min : float or None
        Measured by the compiled test program, ns per step.
    reps : int or None
        Timed passes over the input sequence.
    python_ns : float or None
        One Python-level CasADi call of the same step, ns (median).
    """

    controller: str
    ops: OpCount
    graph_ops: OpCount
    ns_median: float | None = None
    ns_min: float | None = None
    reps: int | None = None
    python_ns: float | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary."""
        return {
            "controller": self.controller,
            "ops": self.ops.as_dict(),
            "graph_ops": self.graph_ops.as_dict(),
            "ns_per_step_median": self.ns_median,
            "ns_per_step_min": self.ns_min,
            "timing_reps": self.reps,
            "python_call_ns": self.python_ns,
        }


def time_exported(
    exp: ExportedController,
    y: np.ndarray,
    ref: np.ndarray,
    compiler: str,
    min_time: float = 0.5,
    folder: Path | None = None,
) -> CostRow:
    """Generate, compile and time ``exp`` on an input sequence (no equality check).

    Uses a temporary folder unless ``folder`` is given.
    """
    with tempfile.TemporaryDirectory(prefix="study-export-") as tmp:
        work = Path(folder) if folder is not None else Path(tmp)
        generate_c(exp, work)
        (work / f"test_{exp.stem}.c").write_text(test_program_text(exp))
        write_table(work / "inputs.csv", input_names(), np.column_stack([y, ref]))
        exe, _ = compile_test(work, exp.stem, compiler)
        res = run_test(exe, work / "inputs.csv", min_time=min_time)
    return CostRow(
        exp.name,
        count_ops(exp.function),
        count_ops(exp.graph_function),
        res.get("ns_per_step_median"),
        res.get("ns_per_step_min"),
        res.get("timing_reps"),
    )


# --------------------------------------------------------------------------- README


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def cost_table(rows: Sequence[CostRow]) -> str:
    """Markdown table of the cost of one step per controller."""
    head = (
        "| controller | + - * / | min/max | exp, sqrt... | total ops | ops before CSE "
        "| ns/step (median) | ns/step (min) | Python CasADi call, ns |\n"
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    )
    body = ""
    for r in rows:
        trans = ", ".join(f"{v} {k}" for k, v in r.ops.transcendental.items()) or "0"
        body += (
            f"| {r.controller} | {r.ops.flops} | {r.ops.minmax} | {trans} | {r.ops.total} "
            f"| {r.graph_ops.total} | {_fmt(r.ns_median)} | {_fmt(r.ns_min)} "
            f"| {_fmt(r.python_ns)} |\n"
        )
    return head + body


def _state_groups(names: Sequence[str]) -> list[tuple[int, int, str]]:
    """Runs of consecutive states with the same base name: (first, last, pattern).

    Index suffixes are replaced by ``_l`` (rule) and ``_i`` (input), e.g. ``af1_xbar_l_i``.
    """
    groups: list[tuple[int, int, str]] = []
    for i, n in enumerate(names):
        m = re.search(r"(_\d+)+$", n)
        if m:
            k = m.group(0).count("_")
            pattern = n[: m.start()] + ("_l", "_l_i")[min(k, 2) - 1]
        else:
            pattern = n
        if groups and groups[-1][2] == pattern and groups[-1][1] == i - 1:
            groups[-1] = (groups[-1][0], i, pattern)
        else:
            groups.append((i, i, pattern))
    return groups


def readme_text(
    exp: ExportedController,
    params_name: str,
    gains_source: str,
    rows: Sequence[CostRow],
    check: dict[str, Any] | None,
    compiler: str | None,
    recording: Recording | None,
) -> str:
    """The README of an export folder (Markdown)."""
    s, m = exp.stem, exp.macro
    ts = exp.controller.sample_time
    ref_unit, ref_meaning = _ref_text(exp)
    sizes = exp.work_sizes()
    out = [
        f"# `{s}`: the {exp.name} controller step in C",
        "",
        f"Exported by `study export --controller {exp.name}` with {gains_source} "
        f"and the `{params_name}` parameter set. CasADi {ca.__version__} code generation: "
        "no dynamic allocation, nothing but the C standard library and `<math.h>`.",
        "",
        "## Files",
        "",
        f"- `{s}.h`, `{s}.c`: the step; the CasADi entry point `{s}_eval(arg, res, iw, w, mem)`"
        f" and the convenience wrapper `{s}_step` (below).",
        f"- `test_{s}.c`: test program: replays `inputs.csv`, compares with `reference.csv`, "
        "times the step.",
        "- `inputs.csv`: recorded measurements y and reference per step"
        + (f" ({recording.road} road, {recording.y.shape[0]} steps)" if recording else "")
        + "; `reference.csv`: the Python/CasADi controller's outputs on them.",
        "- `cost.json`: operation counts, timings, equality check; `manifest.json`: the run.",
        "",
        "## Use",
        "",
        "```c",
        f'#include "{s}.h"',
        f"double xc[{m}_NXC], y[{m}_NY], aux[{m}_NAUX], i_v;",
        f"memcpy(xc, {s}_x0, sizeof xc);           /* once, at start-up */",
        f"/* every {ts:g} s ({1 / ts:g} Hz): sample y, then */",
        f"{s}_step(xc, y, ref, xc, &i_v, aux);   /* apply i_v until the next sample */",
        "```",
        "",
        f"Sample rate: {1 / ts:g} Hz (Ts = {ts:g} s, `{m}_TS`). The valve current i_v is held "
        "constant over the period (zero-order hold), as in the simulations.",
        "The wrapper keeps its work arrays in static storage: it is not re-entrant (one "
        f"controller per program or thread; for several, call `{s}_eval` with your own "
        "arrays). `xc_next` may be the same array as `xc`. It returns 0 on success.",
        "",
        "Build (any C99 compiler):",
        "",
        "```sh",
        f"cc {' '.join(CFLAGS)} -o test_{s} test_{s}.c {s}.c -lm",
        f"./test_{s} inputs.csv outputs.csv reference.csv 0.5",
        "```",
        "",
        "`-ffp-contract=off` forbids fused multiply-add so that the C results round exactly "
        "like CasADi; the controller works without it, the bitwise check then may not.",
        "",
        "## Inputs",
        "",
        "| argument | index | name | unit | meaning | used |",
        "|---|---:|---|---|---|---|",
    ]
    for i, n in enumerate(MEAS_NAMES):
        unit = OUTPUT_UNITS.get(n, OUTPUT_UNITS.get(n.replace("_", ""), "-"))
        used = "yes" if exp.inputs_used.get(n) else "no"
        out.append(f"| y | {i} | {n} | {unit} | {MEAS_DESCRIPTIONS.get(n, n)} | {used} |")
    used = "yes" if exp.inputs_used.get("ref") else "no"
    out.append(f"| ref | - | ref | {ref_unit} | {ref_meaning} | {used} |")
    out.append(f"| xc | 0..{exp.nxc - 1} | controller state | | see state layout | yes |")
    out += [
        "",
        "Measurements are physical SI values at the sample instant (p_L in Pa, x_v in m, "
        "not the scaled simulation states).",
        "",
        "## Outputs",
        "",
        "| argument | index | name | unit | meaning |",
        "|---|---:|---|---|---|",
        f"| xc_next | 0..{exp.nxc - 1} | controller state | | state for the next step |",
        "| i_v | - | i_v | A | servo-valve current command |",
    ]
    for i, n in enumerate(exp.aux_names):
        out.append(
            f"| aux | {i} | {n} | {OUTPUT_UNITS.get(n, '-')} | {AUX_DESCRIPTIONS.get(n, n)} |"
        )
    out += [
        "",
        f"## State layout (`{m}_NXC` = {exp.nxc}, initial value `{s}_x0`)",
        "",
        "| indices | name | unit |",
        "|---|---|---|",
    ]
    for a, b, pat in _state_groups(exp.controller.state_names):
        idx = f"{a}" if a == b else f"{a}..{b}"
        out.append(f"| {idx} | {pat} | {_state_unit(pat)} |")
    if exp.nxc > 1 and exp.name in ("af", "af-afc"):
        out += [
            "",
            "Fuzzy parameters per system: ybar_l (9 rules), then xbar_l_i and sigma_l_i "
            "(rule l, input i; row-major), all normalised; they are learned online.",
        ]
    out += [
        "",
        "## Baked gains",
        "",
        "| gain | value | unit | meaning |",
        "|---|---:|---|---|",
    ]
    for spec in exp.controller.gains:
        out.append(f"| {spec.name} | {exp.gains[spec.name]!r} | {spec.unit} | {spec.description} |")
    out += [
        "",
        "## Memory",
        "",
        f"CasADi work sizes of `{s}_eval` (macros `{s}_eval_SZ_*`): sz_arg = {sizes['sz_arg']}, "
        f"sz_res = {sizes['sz_res']} pointers, sz_iw = {sizes['sz_iw']} integers, "
        f"sz_w = {sizes['sz_w']} doubles. The wrapper holds them, and a copy of xc, in static "
        f"arrays ({8 * (sizes['sz_w'] + exp.nxc)} bytes of doubles).",
        "",
        "## Cost of one control step",
        "",
        "Operations counted from the expression graph of the exported step (`+ - * /` with "
        "negation, x*x and x+x; min/max and transcendental calls separately; 'total ops' "
        "counts each once; 'ops before CSE' is the graph the Python controller evaluates, "
        "before common-subexpression elimination). Times: the compiled test program "
        "replaying the recorded sequence, median over passes"
        + (f", {Path(compiler).name} `{' '.join(CFLAGS)}`" if compiler else "")
        + "; the last column is one call of the same step from Python (CasADi virtual "
        "machine, call overhead included).",
        "",
        cost_table(rows).rstrip(),
        "",
    ]
    if rows:
        mine = next((r for r in rows if r.controller == exp.name), None)
        if mine and mine.ns_median:
            out.append(
                f"At {1 / ts:g} Hz one {exp.name} step takes {mine.ns_median:.3g} ns, "
                f"{100 * mine.ns_median * 1e-9 / ts:.3g} % of the control period on this "
                "machine."
            )
            out.append("")
    if check is not None:
        out += [
            "## Check",
            "",
            f"C outputs vs the Python/CasADi controller over {check['steps']} steps (learning "
            f"included): largest relative deviation {check['max_rel_err']:.3g} "
            f"({check['worst_signal']}), tolerance {TOLERANCE:g}: "
            f"{'PASS' if check['passed'] else 'FAIL'}; {check['bitwise_equal']} of "
            f"{check['signals']} signals are bitwise equal over the whole run.",
            "",
        ]
    return "\n".join(out)
