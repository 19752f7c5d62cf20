r"""The fast path: the closed loop as one fixed-step RK4 Function compiled to C.

The same loop as the CVODES path (:mod:`._loop`, docs/simulation.md: plant, observer,
controller, watermark restarted from its anchors, replay selection by ``if_else``, energy
accumulator), with the step's ODE integrated by ``rk4_substeps`` classical RK4 steps of
``h = dt / rk4_substeps`` instead of CVODES.  One sample step of one run is an SX Function
``(s, w, xi, att, theta) -> (s_next, out)``.  It is compiled as a lane kernel
(:mod:`._lanes`: 4 runs per SIMD vector, one ``ctypes`` call advances the whole batch by
up to :data:`RK4_CHUNK_STEPS` steps on numpy memory); where the emitter cannot print it,
``mapaccum`` of :data:`RK4_CHUNK_STEPS` steps is compiled by CasADi's code generator
(``signals/_compiled.py``) and called run by run through ``Function.buffer()``.  Both are
cached on disk by content.  A shorter stretch is padded with zero inputs on the CasADi
path and its extra steps dropped, so one compiled length serves.

Each run keeps its own arithmetic (no shared error control), so a run inside a batch is bit
for bit its single run, and the C code equals CasADi's virtual machine bit for bit (compiled
without floating-point contraction); without a C compiler the same Function runs on the VM.
"""

from __future__ import annotations

import threading
import warnings
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .._validation import FloatArray
from ..gains import Gains
from ..model.plant import Plant
from ..signals._compiled import bind, compile_function
from ..signals.watermarks import Watermark
from ._lanes import LaneKernel, lane_kernel
from ._loop import Layout, _single_run_functions

__all__ = ["Rk4Loop", "Rk4Settings", "LeanChunk", "RK4_CHUNK_STEPS", "rk4_chunk"]

#: Steps per compiled call and per Python-level chunk of the fast path (inputs drawn,
#: statistics folded in).  CasADi's code: one run per call, its buffers (about 200 bytes
#: per step for the robot) stay in the CPU cache (16k run-steps per call, B = 16 runs
#: mapped, was 1.5-4x slower per step than 8k); the lane kernel reads each run's inputs
#: as a stream and keeps only its 4 runs' values in registers.
RK4_CHUNK_STEPS = 1000


def rk4_chunk(n_steps: int) -> int:
    """Steps per compiled call of one run."""
    return max(1, min(RK4_CHUNK_STEPS, n_steps))


@dataclass(frozen=True)
class Rk4Settings:
    """How the fast path integrates a step (the counterpart of ``SolverSettings``)."""

    substeps: int
    h: float
    backend: str
    note: str
    vector_math: bool = False  # libmvec's sin, cos, ...: within 4 ulp of libm's

    def describe(self) -> str:
        """Human-readable summary for messages and result settings."""
        where = "compiled C" if self.backend == "c" else "CasADi virtual machine"
        if self.vector_math:
            where += " (AVX2, libmvec)"
        return f"rk4, {self.substeps} step(s) of h = {self.h:g} s per sample, {where}"


def rk4_step_function(
    plant: Plant, gains: Gains, watermark: Watermark, lay: Layout, dt: float, substeps: int
) -> tuple[ca.Function, ca.Function]:
    """One sample step of one run by RK4, ``(s, w, xi, att, theta) -> (s_next, out)`` with
    ``out = (energy increment, sample-time outputs)``; ``(w, xi, att, theta)`` are the
    pieces of the parameter vector q (noise, watermark sample, attack rows, anchor), so that
    each is read from its own buffer.  Also the sample-time outputs alone ``(s, q) -> O``."""
    out1, ode1 = _single_run_functions(plant, gains, watermark, lay, dt)
    qs, os_ = lay.q_slices(), lay.out_slices()
    s = ca.SX.sym("s", lay.n_s)
    w = ca.SX.sym("w", qs["nu"].stop - qs["omega"].start)
    xi = ca.SX.sym("xi", qs["xi"].stop - qs["xi"].start)
    att = ca.SX.sym("att", qs["y_par"].stop - qs["du"].start)
    th = ca.SX.sym("theta", lay.n_theta)
    q = ca.vertcat(w, xi, att, th)  # the order of Layout.q_slices
    O = out1(s, q)
    po = ca.vertcat(q[qs["omega"]], O[os_["y_rec"]], q[qs["xi"]], q[qs["du"]], q[qs["replace"]])
    z = ca.vertcat(s, th, 0)
    h = dt / substeps
    for _ in range(substeps):
        k1 = ode1(z, po)
        k2 = ode1(z + (0.5 * h) * k1, po)
        k3 = ode1(z + (0.5 * h) * k2, po)
        k4 = ode1(z + h * k3, po)
        z = z + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
    step = ca.Function(
        "rk4_step", [s, w, xi, att, th], [z[: lay.n_s], ca.vertcat(dt * z[lay.n_int - 1], O)],
        ["s", "w", "xi", "att", "theta"], ["s_next", "out"],
    )  # fmt: skip
    return step, out1


@dataclass(frozen=True)
class LeanChunk:
    """What a summary keeps of a chunk of ``L`` steps of ``B`` runs."""

    final: FloatArray  # (B, n_s) states after the last step
    increments: FloatArray  # (B, L) energy increments
    y_sent: FloatArray  # (B, L, p)
    xi: FloatArray  # (B, L, m)


class Rk4Loop:
    """The compiled RK4 loop of one (plant, gains, watermark, dt, substeps, batch size).

    Attributes
    ----------
    layout : Layout
        Sizes of the per-run vectors (as the CVODES loop).
    solver : Rk4Settings
        Substeps, step and backend (``"c"`` or ``"vm"``).
    steps : int
        Steps per compiled call (of every run of the batch).
    outputs : casadi.Function
        ``(S, Q) -> OUT`` sample-time outputs of the stacked runs (as ``CompiledLoop``).
    """

    def __init__(
        self,
        plant: Plant,
        gains: Gains,
        watermark: Watermark,
        dt: float,
        substeps: int,
        batch_size: int,
        n_steps: int,
    ) -> None:
        lay = Layout(plant.n_states, plant.n_inputs, plant.n_outputs, watermark.n_states)
        self.layout, self.dt, self.batch_size = lay, float(dt), int(batch_size)
        B = self.batch_size
        self.steps = rk4_chunk(n_steps)
        step, out1 = rk4_step_function(plant, gains, watermark, lay, self.dt, int(substeps))
        self._kernel: LaneKernel | None
        self._kernel, note = lane_kernel(step)
        backend = "c"
        if self._kernel is None:  # CasADi's generated code, or its VM
            compiled = compile_function(step.mapaccum("rk4_run", self.steps))
            self._run, backend, note = compiled.function, compiled.backend, compiled.note
            self._buf, self._eval = self._run.buffer()
        vector = self._kernel is not None and self._kernel.vector_math
        self.solver = Rk4Settings(int(substeps), self.dt / substeps, backend, note, vector)
        if backend != "c":
            warnings.warn(
                f"integrator='rk4' runs on CasADi's virtual machine, about 25x slower than "
                f"compiled C: {note} (install gcc or set $CC)",
                UserWarning,
                stacklevel=2,
            )
        S = ca.SX.sym("S", lay.n_s * B)
        Q = ca.SX.sym("Q", lay.n_q * B)
        O = out1.map(B)(ca.reshape(S, lay.n_s, B), ca.reshape(Q, lay.n_q, B))
        self.outputs = ca.Function("rk4_outputs", [S, Q], [ca.vec(O)], ["S", "Q"], ["OUT"])
        C = 0 if self._kernel is not None else self.steps  # CasADi's calls: reused buffers
        self._after = np.zeros((B, C, lay.n_s))
        self._out = np.zeros((B, C, 1 + lay.n_out))
        self._pads = [np.zeros((C, step.size1_in(i))) for i in range(1, 5)]  # short calls
        self._lock = threading.Lock()  # one buffer object per loop: one caller at a time
        self._bound_out: tuple[Any, ...] = ()
        n_out = 1 + lay.n_out
        self._all_rows = np.arange(n_out, dtype=np.intc)
        os_ = lay.out_slices()
        lean = [0, *range(1 + os_["y_sent"].start, 1 + os_["y_sent"].stop),
                *range(1 + os_["xi"].start, 1 + os_["xi"].stop)]  # fmt: skip
        self._lean_rows = np.array(lean, dtype=np.intc)

    def advance_lean(self, S: FloatArray, blk: Any, bound: float) -> LeanChunk | None:
        """As :meth:`advance`, keeping only what a summary needs: the final states, the
        energy increments, ``y_sent`` and ``xi`` (the lane kernel writes only these rows;
        CasADi's code runs run by run from buffers that stay in the CPU cache).  None if a
        state is non-finite or beyond ``bound`` (the caller then runs :meth:`advance` to
        locate it)."""
        L, lay = blk.attack.shape[1], self.layout
        if self._kernel is not None:
            S = np.array(S, dtype=np.float64, order="C")  # advanced in place
            out = np.empty((self.batch_size, L, self._lean_rows.size))
            if not self._kernel(S, _pieces(blk, L), len(blk.theta) == 1, None, out,
                                self._lean_rows, bound):  # fmt: skip
                return None
            p = lay.p
            return LeanChunk(S, out[:, :, 0], out[:, :, 1 : 1 + p], out[:, :, 1 + p :])
        os_ = lay.out_slices()
        ys, xs = os_["y_sent"], os_["xi"]
        B = self.batch_size
        final = np.empty((B, lay.n_s))
        inc, y, xi = np.empty((B, L)), np.empty((B, L, lay.p)), np.empty((B, L, lay.m))
        a, o = self._after[0], self._out[0]  # one run's buffers, reused: stay in cache
        s = np.ascontiguousarray(S, dtype=np.float64)
        with self._lock:
            for b in range(B):
                self._call(s[b], blk, b, L, a, o)
                av = a[:L]
                if not (av.max() <= bound and av.min() >= -bound):  # NaN fails both
                    return None
                final[b] = av[L - 1]
                inc[b] = o[:L, 0]
                y[b] = o[:L, 1 + ys.start : 1 + ys.stop]
                xi[b] = o[:L, 1 + xs.start : 1 + xs.stop]
        return LeanChunk(final, inc, y, xi)

    def _call(
        self, s: FloatArray, blk: Any, b: int, L: int, after: FloatArray, out: FloatArray
    ) -> None:
        """One compiled call for run ``b`` of ``blk`` (padded when ``L`` is short)."""
        pieces = [blk.noise[b], blk.xi[b], blk.attack[b], blk.theta_of(b)]
        if L == self.steps:
            args = [np.ascontiguousarray(p, dtype=np.float64) for p in pieces]
        else:  # padding: zero inputs after L, those steps dropped
            for pad, arr in zip(self._pads, pieces, strict=True):
                pad[:L], pad[L:] = arr, 0.0
            args = self._pads
        bound = self._bound_out
        if not bound or bound[0] is not after or bound[1] is not out:
            bind(self._buf, [], [after, out])  # a summary's runs reuse the same two buffers
            self._bound_out = (after, out)
        bind(self._buf, [s, *args])
        self._eval()

    def advance(self, S: FloatArray, blk: Any) -> tuple[FloatArray, FloatArray]:
        """Steps from states ``S`` ``(B, n_s)`` with the inputs of ``blk`` (a block of ``L``
        samples, at most :attr:`steps`; each run's pieces ``(L, rows)`` are read in place):
        the states after each step ``(B, L, n_s)`` and the step outputs ``(B, L, 1 +
        n_out)``, written in place.  The returned arrays are reused by the next call."""
        L = blk.attack.shape[1]
        if self._kernel is not None:
            B, n_out = self.batch_size, self._all_rows.size
            S = np.array(S, dtype=np.float64, order="C")
            after, out = np.empty((B, L, self.layout.n_s)), np.empty((B, L, n_out))
            self._kernel(S, _pieces(blk, L), len(blk.theta) == 1, after, out,
                         self._all_rows, np.inf)  # fmt: skip
            return after, out
        s = np.ascontiguousarray(S, dtype=np.float64)
        with self._lock:
            for b in range(self.batch_size):
                self._call(s[b], blk, b, L, self._after[b], self._out[b])
        return self._after[:, :L], self._out[:, :L]


def _pieces(blk: Any, L: int) -> list[FloatArray]:
    """A block's inputs as the lane kernel's dense arrays: noise, xi and attack rows
    ``(B, L, rows)``, and the anchors ``(B, L, n_theta)`` or, shared, ``(L, n_theta)``."""
    theta = blk.theta[0] if len(blk.theta) == 1 else np.stack(blk.theta)
    return [np.ascontiguousarray(a, dtype=np.float64) for a in
            (blk.noise, blk.xi, blk.attack, theta)]  # fmt: skip
