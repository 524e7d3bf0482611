"""The closed-loop rollout of many samples at once, vectorised across samples in C.

CasADi's JIT compiles the scalar step: one sample, ~1 ns per instruction, and the C
compiler cannot vectorise across samples because every call advances one. Here the very
same step Function (its SX algorithm, instruction by instruction) is written out as C in
*structure-of-arrays* form: every variable is a GCC vector of ``lanes`` doubles, one per
sample, so every instruction is one SIMD instruction across samples (AVX2/AVX-512 with
``-march=native``; exp, tanh, ... through glibc's libmvec). The C is in static single
assignment form; what depends on the plant parameters and gains only is computed once per
block of samples, and a division by such a value becomes a multiplication by its
reciprocal, computed once. One generated function advances blocks of ``lanes`` samples
through all N control periods::

    rollout(x0, W, P, g) -> Y (ny x B x N)   [and X (nx x B x N), the states x_1..x_N]

No dynamics are written here: the C is a transcription of ``loop.step``'s instruction list
(:meth:`casadi.Function.instruction_id` and friends), so any change to the plant, the
controllers or a sensor model in :mod:`models.closed_loop` reaches this path unchanged.

Numbers: the operations of the scalar path in its order; differences come only from the
vector ``exp``/``tanh`` of libmvec (a few ulp), fused multiply-adds and the reciprocals
(<= 1 ulp each), so results agree with :func:`models.simulator.rollout_function` to about
1e-12 of each signal's peak (tests/test_speed_paths.py). IEEE semantics are kept (no
``-ffinite-math-only``): a diverging run still gives NaN or inf, which the divergence
checks rely on; ``fmin``/``fmax`` keep C's NaN rules (the other operand is returned), as in
CasADi's generated code.

The compiled library is cached in the temporary directory by a hash of its source and
flags; a pickled :class:`BatchedRollout` carries its source and recompiles on load (Dask
workers on other machines, spawn start method).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

#: Default SIMD width in samples (4 doubles: one AVX2 register). The Monte Carlo uses 8 for
#: chunks of 8 samples or more (``study.montecarlo.evaluation.kernel_lanes``; faster where
#: the CPU has AVX-512, benchmarks/bench_speed.py) and 4 for the 4-sample chunks of small runs.
DEFAULT_LANES = 4

#: Default compiler flags (measured in benchmarks/bench_speed.py; see docs/PERFORMANCE.md):
#: no errno and no trapping let sqrt vectorise; NaN and inf keep their IEEE meaning.
DEFAULT_FLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math")


class KernelError(RuntimeError):
    """The batched kernel cannot be generated or compiled (the caller falls back)."""


def _select(mask: str, a: str, b: str) -> str:
    """Lane-wise ``mask ? a : b`` (GCC vector extensions: a mask is -1 or 0 per lane)."""
    return f"(vd)((({mask}) & (vl)({a})) | (~({mask}) & (vl)({b})))"


def _truth(mask: str) -> str:
    return f"(vd)((vl)ONE & ({mask}))"  # 1.0 where the mask is set, else 0.0


#: CasADi operation -> C expression of its operands (vector variables a, b). ``fmin`` and
#: ``fmax`` keep C's rules (the other operand when one is NaN), as CasADi's generated code.
#: An operation not in these tables makes :func:`kernel_source` raise KernelError (the
#: caller then uses the scalar path).
_BINARY = {
    ca.OP_ADD: lambda a, b: f"{a} + {b}",
    ca.OP_SUB: lambda a, b: f"{a} - {b}",
    ca.OP_MUL: lambda a, b: f"{a} * {b}",
    ca.OP_DIV: lambda a, b: f"{a} / {b}",
    ca.OP_FMIN: lambda a, b: _select(f"({a} < {b}) | ({b} != {b})", a, b),
    ca.OP_FMAX: lambda a, b: _select(f"({a} > {b}) | ({b} != {b})", a, b),
    ca.OP_POW: lambda a, b: f"v_pow({a}, {b})",
    ca.OP_CONSTPOW: lambda a, b: f"v_pow({a}, {b})",
    ca.OP_ATAN2: lambda a, b: f"v_atan2({a}, {b})",
    ca.OP_FMOD: lambda a, b: f"v_fmod({a}, {b})",
    ca.OP_COPYSIGN: lambda a, b: f"v_copysign({a}, {b})",
    ca.OP_LT: lambda a, b: _truth(f"{a} < {b}"),
    ca.OP_LE: lambda a, b: _truth(f"{a} <= {b}"),
    ca.OP_EQ: lambda a, b: _truth(f"{a} == {b}"),
    ca.OP_NE: lambda a, b: _truth(f"{a} != {b}"),
    ca.OP_AND: lambda a, b: _truth(f"({a} != 0.0) & ({b} != 0.0)"),
    ca.OP_OR: lambda a, b: _truth(f"({a} != 0.0) | ({b} != 0.0)"),
    ca.OP_IF_ELSE_ZERO: lambda a, b: f"(vd)(({a} != 0.0) & (vl)({b}))",
}
_UNARY = {
    ca.OP_ASSIGN: lambda a: a,
    ca.OP_NEG: lambda a: f"-{a}",
    ca.OP_TWICE: lambda a: f"2.0 * {a}",
    ca.OP_SQ: lambda a: f"{a} * {a}",
    ca.OP_INV: lambda a: f"1.0 / {a}",
    ca.OP_NOT: lambda a: _truth(f"{a} == 0.0"),
    **{
        getattr(ca, f"OP_{name.upper()}"): (lambda n: lambda a: f"v_{n}({a})")(name)
        for name in (
            "sqrt",
            "fabs",
            "exp",
            "log",
            "tanh",
            "sinh",
            "cosh",
            "sin",
            "cos",
            "tan",
            "atan",
            "asin",
            "acos",
            "floor",
            "ceil",
            "sign",
        )
    },
}

# element-wise math, lane by lane (the compiler vectorises sqrt, floor, ceil; exp, log,
# tanh, sin, cos and pow go to glibc's libmvec on x86-64 Linux when it is there)
_HELPERS = r"""
#define LANEWISE1(name, expr) static inline vd v_##name(vd a) { vd r; \
  for (int j = 0; j < L; ++j) { double x = a[j]; r[j] = (expr); } return r; }
#define LANEWISE2(name, expr) static inline vd v_##name(vd a, vd b) { vd r; \
  for (int j = 0; j < L; ++j) { double x = a[j], y = b[j]; r[j] = (expr); } return r; }
LANEWISE1(sqrt, sqrt(x))
LANEWISE1(fabs, fabs(x))
LANEWISE1(sinh, sinh(x))
LANEWISE1(cosh, cosh(x))
LANEWISE1(tan, tan(x))
LANEWISE1(atan, atan(x))
LANEWISE1(asin, asin(x))
LANEWISE1(acos, acos(x))
LANEWISE1(floor, floor(x))
LANEWISE1(ceil, ceil(x))
LANEWISE1(sign, x > 0.0 ? 1.0 : (x < 0.0 ? -1.0 : x))
LANEWISE2(atan2, atan2(x, y))
LANEWISE2(fmod, fmod(x, y))
LANEWISE2(copysign, copysign(x, y))
#if USE_LIBMVEC && defined(__AVX512F__) && L % 8 == 0
typedef double v8d __attribute__((vector_size(64)));
#define MVEC1(name) v8d _ZGVeN8v_##name(v8d); static inline vd v_##name(vd a) { vd r; \
  for (int j = 0; j < L; j += 8) { v8d x; __builtin_memcpy(&x, (double *)&a + j, 64); \
  x = _ZGVeN8v_##name(x); __builtin_memcpy((double *)&r + j, &x, 64); } return r; }
MVEC1(exp) MVEC1(log) MVEC1(tanh) MVEC1(sin) MVEC1(cos)
v8d _ZGVeN8vv_pow(v8d, v8d);
static inline vd v_pow(vd a, vd b) { vd r; for (int j = 0; j < L; j += 8) { v8d x, y;
  __builtin_memcpy(&x, (double *)&a + j, 64); __builtin_memcpy(&y, (double *)&b + j, 64);
  x = _ZGVeN8vv_pow(x, y); __builtin_memcpy((double *)&r + j, &x, 64); } return r; }
#elif USE_LIBMVEC
typedef double v4d __attribute__((vector_size(32)));
#define MVEC1(name) v4d _ZGVdN4v_##name(v4d); static inline vd v_##name(vd a) { vd r; \
  for (int j = 0; j < L; j += 4) { v4d x; __builtin_memcpy(&x, (double *)&a + j, 32); \
  x = _ZGVdN4v_##name(x); __builtin_memcpy((double *)&r + j, &x, 32); } return r; }
MVEC1(exp) MVEC1(log) MVEC1(tanh) MVEC1(sin) MVEC1(cos)
v4d _ZGVdN4vv_pow(v4d, v4d);
static inline vd v_pow(vd a, vd b) { vd r; for (int j = 0; j < L; j += 4) { v4d x, y;
  __builtin_memcpy(&x, (double *)&a + j, 32); __builtin_memcpy(&y, (double *)&b + j, 32);
  x = _ZGVdN4vv_pow(x, y); __builtin_memcpy((double *)&r + j, &x, 32); } return r; }
#else
LANEWISE1(exp, exp(x))
LANEWISE1(log, log(x))
LANEWISE1(tanh, tanh(x))
LANEWISE1(sin, sin(x))
LANEWISE1(cos, cos(x))
LANEWISE2(pow, pow(x, y))
#endif
"""


def kernel_source(
    step: ca.Function,
    lanes: int = DEFAULT_LANES,
    *,
    reciprocals: bool = True,
    libmvec: bool = True,
    segment: int | None = None,
) -> str:
    """C source of the structure-of-arrays rollout of ``step`` (see the module docstring).

    Parameters
    ----------
    step : casadi.Function
        SX Function ``(x, w, p, g) -> (x_next, y)`` of :mod:`models.closed_loop`.
    lanes : int
        Samples advanced together (a power of two; the SIMD width of the generated code).
    reciprocals : bool
        Divide by a run-invariant value as a multiplication by its reciprocal (computed
        once per block); False keeps every division as CasADi evaluates it.
    libmvec : bool
        Vector ``exp``/``tanh``/... from glibc's libmvec where available; False: the scalar
        glibc functions lane by lane (the values of CasADi's own evaluation).
    segment : int or None
        Split the per-period instructions into functions of about this many instructions
        (values crossing a boundary go through memory): the C compiler's register
        allocation grows faster than linearly with a function's size, and a step with
        derivatives has 10 000 to 25 000 instructions (:mod:`models.batched_sensitivity`).
        None: one function (the Monte Carlo's kernel).

    Raises
    ------
    KernelError
        ``step`` is not an SX Function of that form, or uses an operation not supported here.
    """
    if not isinstance(lanes, int) or lanes < 1 or lanes & (lanes - 1):
        raise ValueError(f"lanes: must be a power of two >= 1, got {lanes!r}")
    if not step.is_a("SXFunction"):
        raise KernelError(f"{step.name()}: the batched kernel needs an SX Function")
    if step.n_in() != 4 or step.n_out() != 2:
        raise KernelError(f"{step.name()}: expected (x, w, p, g) -> (x_next, y)")
    nx, nw, npar = (step.nnz_in(i) for i in range(3))
    ny = step.nnz_out(1)
    if nw != 3 or step.nnz_out(0) != nx:
        raise KernelError(f"{step.name()}: expected w of 3 values and x_next like x")
    pre, body = _transcribe(step, reciprocals)
    segments = ""
    if segment is not None and len(body) > segment:
        segments, body, stores = _segmented(pre, body, int(segment))
        pre = pre + stores
    hoisted = "\n    ".join(pre)
    instructions = "\n      ".join(body)
    return f"""/* generated by suspension_study.models.batched_rollout from {step.name()} */
#include <math.h>
#define L {lanes}
#define NX {nx}
#define NP {npar}
#define NY {ny}
#if defined(__x86_64__) && defined(__linux__) && defined(__AVX2__) && L % 4 == 0 && HAVE_MVEC \
    && {int(libmvec)}
#define USE_LIBMVEC 1
#else
#define USE_LIBMVEC 0
#endif
typedef double vd __attribute__((vector_size(8 * L)));
typedef long long vl __attribute__((vector_size(8 * L)));
static const vd ZERO = {{0.0}};
#define ONE (ZERO + 1.0)
{_HELPERS}
{segments}
/* Samples b_begin..b_end-1 of B, N periods. x0: NX (shared) or B x NX; W: 3 rows of
   stride ws, sample b starting at column b*wb (wb = 0: one road for all); P: B x NP;
   g: the shared gains; Y: NY x B x N; X (may be NULL): NX x B x N. Arrays are C-ordered doubles. */
int rollout(int B, int b_begin, int b_end, int N, const double *x0, int x0_per_sample,
            const double *W, long ws, long wb, const double *P, const double *g, double *Y,
            double *X)
{{
  vd xs[NX > 0 ? NX : 1], xn[NX > 0 ? NX : 1], wk[3], pp[NP], yy[NY];
  for (int b0 = b_begin; b0 < b_end; b0 += L) {{
    int nl = b_end - b0 < L ? b_end - b0 : L;
    long lane_b[L];
    for (int j = 0; j < L; ++j) lane_b[j] = b0 + (j < nl ? j : nl - 1);  /* pad: repeat */
    for (int j = 0; j < L; ++j) {{
      for (int i = 0; i < NP; ++i) pp[i][j] = P[lane_b[j] * NP + i];
      for (int i = 0; i < NX; ++i) xs[i][j] = x0_per_sample ? x0[lane_b[j] * NX + i] : x0[i];
    }}
    {hoisted}
    for (int k = 0; k < N; ++k) {{
      for (int r = 0; r < 3; ++r)
        for (int j = 0; j < L; ++j) wk[r][j] = W[r * ws + lane_b[j] * wb + k];
      {instructions}
      for (int j = 0; j < nl; ++j) {{
        long col = (long)(b0 + j) * N + k;
        for (int i = 0; i < NY; ++i) Y[(long)i * B * N + col] = yy[i][j];
        if (X) for (int i = 0; i < NX; ++i) X[(long)i * B * N + col] = xn[i][j];
      }}
      for (int i = 0; i < NX; ++i) xs[i] = xn[i];
    }}
  }}
  return 0;
}}
"""


def _transcribe(step: ca.Function, reciprocals: bool) -> tuple[list[str], list[str]]:
    """The step's instructions as C statements on lane vectors: those that depend on ``p``
    and ``g`` only (computed once per block of samples) and those of every period."""
    pre: list[str] = []  # per block of samples: what depends on p and g only
    body: list[str] = []  # per control period
    src_in = ("xs[{i}]", "wk[{i}]", "pp[{i}]", "ZERO + g[{i}]")  # g is shared: broadcast
    slot: dict[int, tuple[str, bool]] = {}  # CasADi work slot -> (C variable, invariant)
    recip: dict[str, str] = {}  # invariant divisor -> its hoisted reciprocal
    for k in range(step.n_instructions()):
        op = step.instruction_id(k)
        out = step.instruction_output(k)
        arg = step.instruction_input(k)
        name = f"a{k}"
        if op == ca.OP_OUTPUT:
            dest = "xn" if out[0] == 0 else "yy"
            body.append(f"{dest}[{out[1]}] = {slot[arg[0]][0]};")
            continue
        if op == ca.OP_INPUT:
            expr, inv = src_in[arg[0]].format(i=arg[1]), arg[0] >= 2
        elif op == ca.OP_CONST:
            value = float(step.instruction_constant(k))
            text = "NAN" if value != value else repr(value).replace("inf", "INFINITY")
            expr, inv = f"ZERO + {text}", True
        elif op in _BINARY:
            (x, x_inv), (y, y_inv) = slot[arg[0]], slot[arg[1]]
            inv = x_inv and y_inv
            if reciprocals and op == ca.OP_DIV and y_inv and not x_inv:
                # a / b with b fixed over the run: a * (1/b), 1/b computed once per block
                # (divisions cost several multiplications; rounding differs by <= 1 ulp)
                if y not in recip:
                    recip[y] = f"r{k}"
                    pre.append(f"vd r{k} = 1.0 / {y};")
                expr = f"{x} * {recip[y]}"
            else:
                expr = _BINARY[op](x, y)
        elif op in _UNARY:
            x, inv = slot[arg[0]]
            expr = _UNARY[op](x)
        else:
            raise KernelError(f"{step.name()}: CasADi operation {op} is not supported")
        (pre if inv else body).append(f"vd {name} = {expr};")
        slot[out[0]] = (name, inv)
    return pre, body


_NAME = re.compile(r"\b[ar]\d+\b")


def _segmented(pre: list[str], body: list[str], size: int) -> tuple[str, list[str], list[str]]:
    """Functions of ``size`` statements of ``body`` (see :func:`kernel_source`).

    Returns the C of the functions, the statements that call them, and the statements that
    declare ``VV``/``HV`` and store the hoisted values the functions read (appended to the
    per-block part). A value defined in
    one function and read in a later one is stored in ``V``, a hoisted value in ``H``; each
    function reads them into local variables of the same name, so the statements are
    unchanged.
    """
    hoisted = {st.split()[1] for st in pre if st.startswith("vd ")}
    chunks = [body[i : i + size] for i in range(0, len(body), size)]
    defined_in: dict[str, int] = {}
    for c, chunk in enumerate(chunks):
        for st in chunk:
            if st.startswith("vd "):
                defined_in[st.split()[1]] = c
    cross: dict[str, int] = {}  # value read in a later function -> index in V
    h_index: dict[str, int] = {}  # hoisted value read in a function -> index in H
    reads: list[list[str]] = []
    for c, chunk in enumerate(chunks):
        seen: dict[str, None] = {}
        for st in chunk:
            rhs = st.split("=", 1)[1]
            for name in _NAME.findall(rhs):
                if name in hoisted:
                    h_index.setdefault(name, len(h_index))
                    seen[name] = None
                elif defined_in.get(name, c) < c:
                    cross.setdefault(name, len(cross))
                    seen[name] = None
        reads.append(list(seen))
    funcs, calls = [], []
    for c, chunk in enumerate(chunks):
        head = [
            f"vd {n} = H[{h_index[n]}];" if n in h_index else f"vd {n} = V[{cross[n]}];"
            for n in reads[c]
        ]
        tail = [
            f"V[{cross[st.split()[1]]}] = {st.split()[1]};"
            for st in chunk
            if st.startswith("vd ") and st.split()[1] in cross
        ]
        text = "\n  ".join(head + chunk + tail)
        funcs.append(
            f"static __attribute__((noinline)) void seg{c}(const vd *restrict xs, "
            "const vd *restrict wk, const vd *restrict H, vd *restrict V, vd *restrict xn, "
            f"vd *restrict yy)\n{{\n  {text}\n}}"
        )
        calls.append(f"seg{c}(xs, wk, HV, VV, xn, yy);")
    decl = [f"vd VV[{max(len(cross), 1)}], HV[{max(len(h_index), 1)}];"]
    stores = [f"HV[{i}] = {n};" for n, i in h_index.items()]
    return "\n".join(funcs), calls, decl + stores


def _compiler() -> str | None:
    return next((c for c in ("gcc", "cc", "clang") if shutil.which(c)), None)


def _kernel_dir() -> str:
    path = os.path.join(tempfile.gettempdir(), f"suspension_study_kernels_{os.getuid()}")
    os.makedirs(path, exist_ok=True)
    return path


def compile_kernel(source: str, flags: tuple[str, ...] = DEFAULT_FLAGS) -> str:
    """Compile ``source`` into a shared library (cached by hash); returns its path.

    Raises
    ------
    KernelError
        No C compiler, or the compilation failed.
    """
    cc = _compiler()
    if cc is None:
        raise KernelError("no C compiler (gcc, cc or clang) on the PATH")
    libs = ["-lm"]
    if sys.platform.startswith("linux"):
        libs = ["-DHAVE_MVEC=1", "-lmvec", "-lm"]
    cmd = [cc, "-shared", "-fPIC", *flags]
    digest = hashlib.sha256("\0".join([source, *cmd, *libs]).encode()).hexdigest()[:24]
    lib = os.path.join(_kernel_dir(), f"rollout_{digest}.so")
    if os.path.exists(lib):
        return lib
    fd, c_path = tempfile.mkstemp(suffix=".c", dir=_kernel_dir())
    with os.fdopen(fd, "w") as fh:
        fh.write(source)
    tmp_lib = c_path[:-2] + ".so"
    try:
        for extra in (libs, ["-DHAVE_MVEC=0", "-lm"]):  # without libmvec where it does not exist
            try:
                res = subprocess.run(
                    [*cmd, c_path, "-o", tmp_lib, *extra], capture_output=True, text=True
                )
            except OSError as exc:
                raise KernelError(f"{cc} could not be run: {exc}") from None
            if res.returncode == 0:
                break
        else:
            raise KernelError(f"{cc} failed: {res.stderr.strip()[:300]}")
        os.replace(tmp_lib, lib)  # atomic: concurrent workers never load half a file
    finally:
        for path in (c_path, tmp_lib):
            if os.path.exists(path):
                os.remove(path)
    return lib


@dataclass(eq=False)
class BatchedRollout:
    """A compiled structure-of-arrays rollout of one closed loop over ``n_steps`` periods.

    Call it with ``x0`` (nx,) or (B, nx), ``W`` (3, N) for one road or (3, B*N) with one
    road per sample (sample-major columns), ``P`` (B, n_p) plant vectors and ``g`` the gain
    vector; it returns ``Y`` (ny, B, N), or ``(Y, X)`` with ``states=True``. ``threads``
    splits the samples over that many threads (the C code runs without the GIL).
    """

    source: str
    nx: int
    ny: int
    n_p: int
    n_g: int
    n_steps: int
    lanes: int
    flags: tuple[str, ...]
    _fn: object = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self._load()

    def _load(self) -> None:
        path = compile_kernel(self.source, self.flags)
        try:
            lib = ctypes.CDLL(path)
        except OSError as exc:
            raise KernelError(f"cannot load {path}: {exc}") from None
        fn = lib.rollout
        dp = ctypes.POINTER(ctypes.c_double)
        fn.argtypes = [
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_int,
            ctypes.c_int,
            dp,
            ctypes.c_int,
            dp,
            ctypes.c_long,
            ctypes.c_long,
            dp,
            dp,
            dp,
            dp,
        ]
        fn.restype = ctypes.c_int
        self._lib = lib
        self._fn = fn

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state.pop("_fn", None)
        state.pop("_lib", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._load()  # recompiles on a machine without the cached library

    def __call__(
        self,
        x0: np.ndarray,
        W: np.ndarray,
        P: np.ndarray,
        g: np.ndarray,
        states: bool = False,
        threads: int = 1,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        P = np.ascontiguousarray(np.atleast_2d(np.asarray(P, dtype=float)))
        B, N = P.shape[0], self.n_steps
        if P.shape[1] != self.n_p:
            raise ValueError(f"P: expected {self.n_p} plant parameters per row, got {P.shape}")
        x0 = np.ascontiguousarray(x0, dtype=float)
        if x0.shape not in ((self.nx,), (B, self.nx)):
            raise ValueError(f"x0: expected ({self.nx},) or ({B}, {self.nx}), got {x0.shape}")
        W = np.ascontiguousarray(W, dtype=float)
        if W.shape == (3, N):
            wb = 0
        elif W.shape == (3, B * N):
            wb = N
        else:
            raise ValueError(f"W: expected (3, {N}) or (3, {B * N}), got {W.shape}")
        g = np.ascontiguousarray(g, dtype=float).ravel()
        if g.size != self.n_g:
            raise ValueError(f"g: expected {self.n_g} gains, got {g.size}")
        Y = np.empty((self.ny, B, N))
        X = np.empty((self.nx, B, N)) if states else None

        def ptr(a):
            return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

        null = ctypes.POINTER(ctypes.c_double)()
        fixed = (ptr(x0), int(x0.ndim == 2), ptr(W), W.shape[1], wb, ptr(P), ptr(g), ptr(Y))
        x_ptr = ptr(X) if X is not None else null

        def run(begin: int, end: int) -> int:
            return self._fn(B, begin, end, N, *fixed, x_ptr)

        if not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads: must be an integer >= 1, got {threads!r}")
        blocks = -(-B // self.lanes)
        if threads == 1 or blocks == 1:
            rets = [run(0, B)]
        else:  # ctypes releases the GIL: blocks of lanes on several cores
            from concurrent.futures import ThreadPoolExecutor

            per = -(-blocks // threads) * self.lanes
            bounds = [(b, min(b + per, B)) for b in range(0, B, per)]
            with ThreadPoolExecutor(len(bounds)) as ex:
                rets = list(ex.map(lambda be: run(*be), bounds))
        if any(rets):
            raise RuntimeError(f"batched rollout failed (return codes {rets})")
        return (Y, X) if states else Y


_CACHE: dict[tuple, tuple[ca.Function, BatchedRollout]] = {}


def batched_rollout(
    step: ca.Function,
    n_steps: int,
    lanes: int = DEFAULT_LANES,
    flags: tuple[str, ...] = DEFAULT_FLAGS,
) -> BatchedRollout:
    """The compiled batched rollout of ``step`` over ``n_steps`` periods (cached).

    Raises
    ------
    KernelError
        Unsupported step, or no working C compiler (use the scalar rollout then).
    """
    if not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ValueError(f"n_steps: must be an integer >= 1, got {n_steps!r}")
    key = (id(step), int(n_steps), lanes, tuple(flags))
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is step:  # the id of a collected Function can be reused
        return hit[1]
    source = kernel_source(step, lanes)
    out = BatchedRollout(
        source=source,
        nx=step.nnz_in(0),
        ny=step.nnz_out(1),
        n_p=step.nnz_in(2),
        n_g=step.nnz_in(3),
        n_steps=int(n_steps),
        lanes=lanes,
        flags=tuple(flags),
    )
    _CACHE[key] = (step, out)
    return out
