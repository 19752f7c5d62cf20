r"""The fast path's step, emitted as C that advances :data:`LANES` runs side by side.

CasADi's code generator writes an SX Function as scalar C (one run at a time; ``map``
calls it run after run), which leaves the CPU's vector units idle.  This module walks the
step Function's instruction list (``Function.instruction_id`` / ``_input`` / ``_output`` /
``_constant``) and writes every instruction for :data:`LANES` runs at once (``w4 = w2 +
w3`` on vectors of GCC's vector extension; libm functions and comparisons lane by lane),
which the C compiler turns into SIMD instructions, and the steps of a whole chunk as one
loop around it, so that a call advances ``B`` runs by ``L`` steps without leaving C.  The
operations and their order are those of CasADi's virtual machine (the same IEEE
operations, the same libm calls, no contraction), so the numbers of the scalar build are
the VM's bit for bit (tests/test_lanes.py); on an AVX2 machine with glibc the default
build calls libmvec's vector functions instead of libm's (:data:`_VECTOR_MATH`, within 4
ulp; docs/simulation.md).  An instruction outside ``_VECTOR`` / ``_BINARY`` / ``_UNARY``
makes :func:`lane_source` return None, and a compiler without the vector extension fails
the build: the caller then keeps CasADi's own generated code.

The kernel's arguments (``B`` runs of ``L`` steps, all arrays C-contiguous float64):
``S (B, n_s)`` states, updated in place; ``W (B, L, n_w)``, ``XI (B, L, m)``, ``ATT (B, L,
n_att)``, ``TH`` (``(B, L, n_theta)``, or one ``(L, n_theta)`` shared: ``th_stride`` 0);
``AFTER (B, L, n_s)`` the states after each step, or NULL; ``OUT (B, L, n_sel)`` the step
outputs of rows ``sel``; ``bound`` and ``bad (B,)``: 1 for a run whose state became
non-finite or left ``[-bound, bound]`` in this call.
"""

from __future__ import annotations

import ctypes
import platform
from collections.abc import Collection, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from .._validation import FloatArray
from ..signals._compiled import compile_library

__all__ = ["LANES", "LaneKernel", "has_avx2", "lane_kernel", "lane_source", "libmvec_functions"]

#: glibc's vector math library (libmvec): the AVX2 variants, 4 doubles per call, of the libm
#: functions printed lane by lane otherwise; glibc 2.22 has sin, cos, exp and log, 2.35 the
#: others (:func:`libmvec_functions` says which this machine has).  Within 4 ulp of the
#: exact value (glibc's manual), not libm's bit pattern.  A cosine took 1.2 ns per argument
#: against 6.9 ns for libm's (a C loop here), and libm's cosine had been a fifth of a
#: Monte-Carlo run's CPU time on the robot (8 per step).
_VECTOR_MATH = {
    ca.OP_SIN: "_ZGVdN4v_sin",
    ca.OP_COS: "_ZGVdN4v_cos",
    ca.OP_EXP: "_ZGVdN4v_exp",
    ca.OP_LOG: "_ZGVdN4v_log",
    ca.OP_TAN: "_ZGVdN4v_tan",
    ca.OP_TANH: "_ZGVdN4v_tanh",
    ca.OP_ATAN: "_ZGVdN4v_atan",
}

#: Flags of the AVX2 build (one variant, no target clones; every symbol resolved at link
#: time), and the library of the vector functions it calls.
_AVX2_FLAGS = ("-mavx2", "-Wl,--no-undefined")
_LIBMVEC = ("-lmvec",)

#: Runs advanced side by side, one AVX2 register of doubles per value (GCC's vector
#: extension: the compiler keeps the step's values in registers, as in CasADi's scalar
#: code).  On the robot's loop, CPU time per run-step: 2, 4 and 8 lanes 72 ns, CasADi's
#: scalar code 115-125 ns; the 8 libm cosines per step are about half of the 72 ns.
LANES = 4

# Printed as CasADi's VM computes them (casadi/core/calculus.hpp).  _VECTOR: whole-vector
# expressions of GCC's vector extension (x, y: vector variables); _BINARY and _UNARY: one
# lane (x, y: lane values), written as a loop over the lanes.
_VECTOR = {
    ca.OP_ADD: "{x} + {y}",
    ca.OP_SUB: "{x} - {y}",
    ca.OP_MUL: "{x} * {y}",
    ca.OP_DIV: "{x} / {y}",
    ca.OP_ASSIGN: "{x}",
    ca.OP_NEG: "-{x}",
    ca.OP_TWICE: "{x} + {x}",
    ca.OP_SQ: "{x} * {x}",
    ca.OP_INV: "bc(1.) / {x}",
}
_BINARY = {
    ca.OP_LT: "(double)({x}<{y})",
    ca.OP_LE: "(double)({x}<={y})",
    ca.OP_EQ: "(double)({x}=={y})",
    ca.OP_NE: "(double)({x}!={y})",
    ca.OP_AND: "(double)({x}&&{y})",
    ca.OP_OR: "(double)({x}||{y})",
    ca.OP_IF_ELSE_ZERO: "({x}==0 ? 0. : {y})",
    ca.OP_POW: "pow({x},{y})",
    ca.OP_CONSTPOW: "pow({x},{y})",
}
_UNARY = {
    ca.OP_NOT: "(double)(!{x})",
    ca.OP_FABS: "fabs({x})",
    ca.OP_SQRT: "sqrt({x})",
    ca.OP_EXP: "exp({x})",
    ca.OP_LOG: "log({x})",
    ca.OP_SIN: "sin({x})",
    ca.OP_COS: "cos({x})",
    ca.OP_TAN: "tan({x})",
    ca.OP_TANH: "tanh({x})",
    ca.OP_ATAN: "atan({x})",
}

_HEAD = """\
#include <math.h>
#define NL {lanes}
typedef double vd __attribute__((vector_size(NL * sizeof(double))));
typedef long long vl __attribute__((vector_size(NL * sizeof(double))));

/* always inlined: compiled inside each clone, so that no vector crosses a call between
   an AVX2 clone and baseline code (their ABIs differ); the AVX2 build passes vectors only
   to libmvec's AVX2 functions */
static inline __attribute__((always_inline)) vd bc(double c) {{
  vd r;
  for (int j = 0; j < NL; ++j) r[j] = c;
  return r;
}}

{isa}int {name}(int B, int L, double *S, const double *W, const double *XI,
           const double *ATT, const double *TH, long th_stride, double *AFTER,
           double *OUT, const int *sel, int n_sel, double bound, int *bad)
{{
  vd {work};
  vd s[{n_s}], sn[{n_s}], o[{n_out}], hi = bc(bound), lo = bc(-bound);
  vl ok;
  long run[NL], o1[NL], o2[NL], o3[NL], o4[NL];
  int g, j, k, r, nb;
  for (g = 0; g < B; g += NL) {{
    nb = B - g < NL ? B - g : NL;
    for (j = 0; j < NL; ++j) {{ run[j] = j < nb ? g + j : g; ok[j] = -1; }}
    for (r = 0; r < {n_s}; ++r) for (j = 0; j < NL; ++j) s[r][j] = S[run[j] * {n_s} + r];
    for (k = 0; k < L; ++k) {{
      for (j = 0; j < NL; ++j) {{
        o1[j] = (run[j] * L + k) * {n_1};
        o2[j] = (run[j] * L + k) * {n_2};
        o3[j] = (run[j] * L + k) * {n_3};
        o4[j] = run[j] * th_stride + (long)k * {n_4};
      }}
"""

_TAIL = """\
      for (r = 0; r < {n_s}; ++r) {{  /* NaN fails both comparisons */
        ok &= (sn[r] <= hi) & (sn[r] >= lo);
        s[r] = sn[r];
      }}
      if (AFTER) for (j = 0; j < nb; ++j) for (r = 0; r < {n_s}; ++r)
        AFTER[(run[j] * L + k) * {n_s} + r] = sn[r][j];
      for (j = 0; j < nb; ++j) for (r = 0; r < n_sel; ++r)
        OUT[(run[j] * L + k) * n_sel + r] = o[sel[r]][j];
    }}
    for (j = 0; j < nb; ++j) {{
      bad[g + j] = ok[j] == 0;
      for (r = 0; r < {n_s}; ++r) S[(g + j) * {n_s} + r] = s[r][j];
    }}
  }}
  return 0;
}}
"""


def _read(i: int, nz: int) -> str:
    """The C expression of lane ``j``'s element ``nz`` of step input ``i`` (1-4) at step
    ``k``."""
    return f"{('W', 'XI', 'ATT', 'TH')[i - 1]}[o{i}[j] + {nz}]"


def _literal(value: float) -> str:
    """An exact C literal (hexadecimal: no rounding in the conversion)."""
    v = float(value)
    if v != v:
        return "NAN"
    if v in (float("inf"), float("-inf")):
        return "INFINITY" if v > 0 else "-INFINITY"
    return v.hex()


#: The kernel's ISA: compiled for AVX2 and for the baseline CPU, chosen when the library is
#: loaded (the scalar build); or for AVX2 only (the build's -mavx2).
_CLONES = """\
/* {n_in} inputs (s, w, xi, att, theta), 2 outputs (s_next, out) of one run's step;
   compiled for AVX2 and for the baseline CPU, chosen when the library is loaded */
#if defined(__x86_64__) && defined(__has_attribute)
#if __has_attribute(target_clones)
__attribute__((target_clones("avx2", "default")))
#endif
#endif
"""
_AVX2 = """\
/* {n_in} inputs (s, w, xi, att, theta), 2 outputs (s_next, out) of one run's step;
   compiled for AVX2, with libmvec's vector functions declared here */
{declarations}
"""


def has_avx2() -> bool:
    """True on x86-64 Linux with glibc when the CPU and the kernel support AVX2 (the flags
    of ``/proc/cpuinfo``): a lane kernel with libmvec's vector functions can run."""
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return False
    if platform.libc_ver()[0] != "glibc":
        return False
    return " avx2 " in f" {_cpu_flags()} "


@lru_cache(maxsize=1)
def libmvec_functions() -> frozenset[str]:
    """The functions of :data:`_VECTOR_MATH` that this machine's libmvec exports, empty
    without AVX2 (:func:`has_avx2`) or without libmvec; looked up once per process."""
    if not has_avx2():
        return frozenset()
    try:
        lib = ctypes.CDLL("libmvec.so.1")
    except OSError:
        return frozenset()
    return frozenset(f for f in _VECTOR_MATH.values() if hasattr(lib, f))


@lru_cache(maxsize=1)
def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def lane_source(
    step: ca.Function, name: str, *, avx2_functions: Collection[str] | None = None
) -> str | None:
    """C source of the lane kernel ``name`` for ``step`` ``(s, w, xi, att, theta) ->
    (s_next, out)`` (dense column vectors), or None if it holds an operation this emitter
    does not print.

    ``avx2_functions`` None: the scalar build, libm's functions lane by lane (the VM's bit
    for bit), for AVX2 and the baseline CPU.  A collection of libmvec names (of
    :data:`_VECTOR_MATH`): the AVX2 build, which calls those of them on whole vectors (it
    needs :data:`_AVX2_FLAGS`, and :data:`_LIBMVEC` if it calls any)."""
    emitted = _emit(step, name, avx2_functions)
    return None if emitted is None else emitted[0]


def _emit(
    step: ca.Function, name: str, avx2_functions: Collection[str] | None
) -> tuple[str, frozenset[str]] | None:
    """:func:`lane_source` and the libmvec functions it calls."""
    vector = frozenset(avx2_functions or ())
    sizes = [step.nnz_in(i) for i in range(step.n_in())]
    n_s, n_out = step.nnz_out(0), step.nnz_out(1)
    if step.n_in() != 5 or step.n_out() != 2 or sizes[0] != n_s:
        return None
    if any(not step.sparsity_in(i).is_dense() for i in range(5)):
        return None
    body, used, calls = [], {0}, set[str]()
    lanes = "for (j = 0; j < NL; ++j) "
    for k in range(step.n_instructions()):
        op, out = step.instruction_id(k), step.instruction_output(k)
        arg = step.instruction_input(k)
        o = f"w{out[0]}"
        if op != ca.OP_OUTPUT:
            used.add(out[0])
        if op == ca.OP_INPUT:
            if arg[0] == 0:
                body.append(f"{o} = s[{arg[1]}];")
            else:
                body.append(f"{lanes}{o}[j] = {_read(arg[0], arg[1])};")
        elif op == ca.OP_OUTPUT:
            body.append(f"{'sn' if out[0] == 0 else 'o'}[{out[1]}] = w{arg[0]};")
        elif op == ca.OP_CONST:
            body.append(f"{o} = bc({_literal(step.instruction_constant(k))});")
        elif op in _VECTOR:
            y = f"w{arg[1]}" if len(arg) > 1 else ""
            body.append(f"{o} = {_VECTOR[op].format(x=f'w{arg[0]}', y=y)};")
        elif op in _BINARY:
            expr = _BINARY[op].format(x=f"w{arg[0]}[j]", y=f"w{arg[1]}[j]")
            body.append(f"{lanes}{o}[j] = {expr};")
        elif _VECTOR_MATH.get(op) in vector:
            calls.add(_VECTOR_MATH[op])
            body.append(f"{o} = {_VECTOR_MATH[op]}(w{arg[0]});")
        elif op in _UNARY:
            body.append(f"{lanes}{o}[j] = {_UNARY[op].format(x=f'w{arg[0]}[j]')};")
        else:
            return None
    loops = "".join(f"      {line}\n" for line in body)
    if avx2_functions is not None:
        declarations = "".join(f"vd {c}(vd);\n" for c in sorted(calls))
        isa = _AVX2.format(n_in=5, declarations=declarations)
    else:
        isa = _CLONES.format(n_in=5)
    fmt = dict(lanes=LANES, name=name, isa=isa,
               work=", ".join(f"w{i}" for i in sorted(used)),
               n_s=n_s, n_out=max(n_out, 1), n_1=sizes[1], n_2=sizes[2], n_3=sizes[3],
               n_4=sizes[4])  # fmt: skip
    return _HEAD.format(**fmt) + loops + _TAIL.format(**fmt), frozenset(calls)


class LaneKernel:
    """The compiled lane kernel of one step Function, called through ``ctypes`` on numpy
    memory (the GIL is released during a call)."""

    def __init__(
        self,
        library: str,
        name: str,
        n_s: int,
        widths: tuple[int, ...],
        *,
        vector_math: bool = False,
    ) -> None:
        fun = getattr(ctypes.CDLL(library), name)
        P = ctypes.c_void_p
        fun.argtypes = [ctypes.c_int, ctypes.c_int, P, P, P, P, P, ctypes.c_long, P, P, P,
                        ctypes.c_int, ctypes.c_double, P]  # fmt: skip
        fun.restype = ctypes.c_int
        self._fun, self.n_s, self.widths = fun, n_s, widths
        self.vector_math = vector_math  # libmvec's functions: within 4 ulp of libm's

    def __call__(
        self,
        S: FloatArray,
        inputs: Sequence[FloatArray],
        shared_theta: bool,
        after: FloatArray | None,
        out: FloatArray,
        sel: NDArray[np.intc],
        bound: float,
    ) -> bool:
        """Advance the runs of ``S`` ``(B, n_s)`` (in place) by ``L`` steps with ``inputs``
        ``(W, XI, ATT, TH)``, each ``(B, L, width)`` (``TH`` ``(L, width)`` if
        ``shared_theta``), writing ``after`` (or not, None) and the rows ``sel`` of the
        step outputs into ``out`` ``(B, L, len(sel))``.  False if a state of a run became
        non-finite or left ``[-bound, bound]``."""
        B, L = out.shape[0], out.shape[1]
        arrays: list[np.ndarray[Any, Any]] = [S, *inputs, out, sel]
        if after is not None:
            arrays.append(after)
        for a in arrays:  # the C code indexes them as dense C-order arrays
            if not a.flags.c_contiguous:
                raise ValueError("lane kernel arrays must be C-contiguous")
        for a, width in zip(inputs, self.widths, strict=True):
            if a.shape[-1] != width or a.dtype != np.float64:
                raise ValueError(f"lane kernel input of width {width} got {a.shape} {a.dtype}")
        th_stride = 0 if shared_theta else L * self.widths[3]
        bad = np.zeros(B, dtype=np.intc)
        self._fun(B, L, S.ctypes.data, *(a.ctypes.data for a in inputs), th_stride,
                  None if after is None else after.ctypes.data, out.ctypes.data,
                  sel.ctypes.data, sel.size, bound, bad.ctypes.data)  # fmt: skip
        return not bad.any()


def lane_kernel(
    step: ca.Function, name: str = "rk4_lanes", *, vector_math: bool = True
) -> tuple[LaneKernel | None, str]:
    """The lane kernel of ``step`` compiled and loaded, or None and why not (an operation
    :func:`lane_source` does not print, no compiler, or the compiler's error).

    With ``vector_math``, on a machine with AVX2 (:func:`has_avx2`), the AVX2 build that
    calls libmvec's vector functions (those :func:`libmvec_functions` finds), and the scalar
    build if that one does not compile, link or load; without, or elsewhere, the scalar
    build, whose numbers are CasADi VM's bit for bit.  The note is the library, the build
    and, after a fallback, why the AVX2 build failed.
    """
    widths = tuple(step.nnz_in(i) for i in range(1, 5))
    builds = ([libmvec_functions()] if vector_math and has_avx2() else []) + [None]
    failed: list[str] = []
    for functions in builds:
        emitted = _emit(step, name, functions)
        if emitted is None:
            return None, "the step holds an operation the lane emitter does not print"
        source, calls = emitted
        flags = () if functions is None else _AVX2_FLAGS
        library, note = compile_library(name, source, flags=flags, libs=_LIBMVEC if calls else ())
        if library is None:
            failed.append(note)
            continue
        try:
            kernel = LaneKernel(library, name, step.nnz_out(0), widths, vector_math=bool(calls))
        except OSError as exc:  # a corrupt or foreign library in the cache
            failed.append(f"could not load {library}: {exc}")
            continue
        if functions is not None:
            names = ", ".join(sorted(c.rsplit("_", 1)[1] for c in calls))
            note += f" (AVX2, libmvec's {names})" if calls else " (AVX2)"
        elif failed:
            note += f" (the AVX2 build failed: {failed[0]})"
        return kernel, note
    return None, "; ".join(failed)
