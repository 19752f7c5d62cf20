r"""CasADi construction of the closed loop: one CVODES step, chained by ``mapaccum``.

Per run the state chained from step to step is ``s = (x, xhat)``.  Within a step CVODES
also integrates the watermark generator theta (restarted from its anchor theta_k, a
tight-tolerance solution of the generator alone: the generator is chaotic, and the loop's
per-step errors would otherwise be amplified by its positive Lyapunov exponent) and the
residual-energy accumulator ``e`` (reset to 0 at every step, so that each increment is
integrated under CVODES' error control; it integrates ``||r||^2 / dt``, the step's mean
energy, so that ``atol`` acts on the scale of g).  Per step the parameters are

``q = (omega, nu, xi_sample, du, replace, replaying, y_replayed, theta_k)``

held constant over ``[t_k, t_k+1)``.  At ``t_k`` the sensor sends
``y_k = C x_k + D u_plant(t_k) + nu_k``; the observer receives ``y_k`` or, while
replaying, ``y_replayed`` (bit for bit, via ``if_else``).  Over the step:

.. math::
   u &= -K\hat x + G\xi,\quad u_{plant} = (1-\rho)u + \delta u,\\
   \dot x &= f(x) + B u_{plant} + \omega,\\
   \dot{\hat x} &= f(\hat x) + B u + L (y_{rec} - C\hat x - D u),\\
   \dot\theta &= \text{rhs}(\theta),\quad \dot e = \|y_{rec} - C\hat x - D u\|^2 / dt.

CVODES is re-initialised at every step (each call of the one-step integrator starts afresh),
which is the restart at every input jump that CasADi's multi-point grid does not do
(casadi issue 3189).  A batch of B runs is one stacked state of size B (2n + n_theta + 1)
integrated by one CVODES instance, so the per-restart overhead is shared.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .._validation import FloatArray, check_int
from ..exceptions import InvalidInputError
from ..gains import Gains
from ..model.plant import Plant
from ..signals import _compiled
from ..signals.watermarks import Watermark
from ._quiet import quiet_casadi
from ._stacked import Layout as Layout  # where the other modules find it
from ._stacked import _single_run_functions, stacked_dae

__all__ = ["SolverSettings", "CompiledLoop", "quiet_casadi"]

#: Compiled ``mapaccum`` lengths kept per loop (a run uses one chunk length and remainders).
_MAX_RUN_LENGTHS = 8

#: Evaluation buffers kept per loop: a run alternates between its chunk length and a
#: remainder per phase; a buffer holds the integrator's work vector (0.6 MB at B = 64).
_MAX_BUFFERS = 2

#: Run-steps on the VM before the loop is compiled to C: compiling costs 0.3-0.4 s the
#: first time (then 0.01 s from the disk cache), about what 100,000 run-steps on the VM
#: cost more than in C (docs/simulation.md).
JIT_AFTER_RUN_STEPS = 100_000

#: CVODES methods: Adams, functional iteration (non-stiff loops) or BDF with Newton.
METHODS = ("adams", "bdf")


@dataclass(frozen=True)
class SolverSettings:
    """CVODES settings of the loop.

    Attributes
    ----------
    rtol, atol : float
        Relative and absolute tolerances (CVODES reltol / abstol).
    method : {"adams", "bdf"}
        Linear multistep method.
    max_num_steps : int
        Maximal number of internal steps per sample step.
    extra : tuple of (str, Any)
        Further CVODES options passed verbatim (``solver_options`` of the Scenario).
    """

    rtol: float
    atol: float
    method: str
    max_num_steps: int = 10000
    extra: tuple[tuple[str, Any], ...] = ()

    def cvodes_options(self) -> dict[str, Any]:
        """Options dict for ``casadi.integrator(..., "cvodes", ...)``."""
        opts: dict[str, Any] = {
            "abstol": self.atol,
            "reltol": self.rtol,
            "max_num_steps": self.max_num_steps,
            # failures are reported by simulate() with the time and the state; SUNDIALS' own
            # per-step warnings and CasADi's "NaN/Inf detected for output ode" (one per
            # right-hand-side evaluation, thousands per failing step) would flood stderr
            "disable_internal_warnings": True,
            "show_eval_warnings": False,
            "regularity_check": True,
        }
        if self.method == "adams":
            opts["linear_multistep_method"] = "adams"
            opts["nonlinear_solver_iteration"] = "functional"
        else:
            opts["linear_multistep_method"] = "bdf"
            opts["nonlinear_solver_iteration"] = "newton"
        opts.update(dict(self.extra))
        return opts

    def describe(self) -> str:
        """Human-readable summary for error messages."""
        return f"rtol={self.rtol:g}, atol={self.atol:g}, method={self.method}"


class CompiledLoop:
    """The closed loop of one (plant, gains, watermark, dt, solver, batch size), compiled.

    Attributes
    ----------
    step : casadi.Function
        ``(S, Q) -> (S_next, OUT)`` for B stacked runs; S is ``(B n_s, 1)``, Q
        ``(B n_q, 1)``, OUT ``(B (1 + n_out), 1)`` with the energy increment first.
    outputs : casadi.Function
        ``(S, Q) -> OUT_without_energy``, the sample-time outputs alone.
    """

    def __init__(
        self,
        plant: Plant,
        gains: Gains,
        watermark: Watermark,
        dt: float,
        solver: SolverSettings,
        batch_size: int,
    ) -> None:
        n, m, p = plant.n_states, plant.n_inputs, plant.n_outputs
        lay = Layout(n=n, m=m, p=p, n_theta=watermark.n_states)
        self.layout = lay
        self.dt = float(dt)
        self.solver = solver
        self.batch_size = int(batch_size)
        self._runs: dict[int, ca.Function] = {}
        self._buffers: OrderedDict[int, tuple[Any, Any, Any]] = OrderedDict()
        self._lock = threading.Lock()  # one buffer per length: one caller at a time
        self._substeps: dict[float, ca.Function] = {}
        out1, ode1 = _single_run_functions(plant, gains, watermark, lay, self.dt)
        self._ode1 = ode1  # compiled in a loop over the runs after JIT_AFTER_RUN_STEPS
        B = self.batch_size
        n_po = n + p + 2 * m + 1  # ODE parameters: omega, y_rec, xi_sample, du, replace

        # Stacked ODE, built symbolically in SX (mapped single-run right-hand side).
        X = ca.SX.sym("X", lay.n_int * B)
        P = ca.SX.sym("P", n_po * B)
        rhs = ode1.map(B)(ca.reshape(X, lay.n_int, B), ca.reshape(P, n_po, B))
        self._dae = {"x": X, "p": P, "ode": ca.vec(rhs)}
        self.rhs = ca.Function("loop_rhs_stacked", [X, P], [ca.vec(rhs)], ["X", "P"], ["ode"])

        self._out1 = out1
        self._wire(out1.map(B))
        #: "vm" until the loop has integrated JIT_AFTER_RUN_STEPS run-steps, then "c" if the
        #: right-hand side could be compiled (the numbers are the same bit for bit)
        self.backend = "vm"
        self.backend_note = f"virtual machine for the first {JIT_AFTER_RUN_STEPS} run-steps"
        self._work, self._tried = 0, False
        self._use(ca.integrator("loop_step", "cvodes", self._dae, 0.0, self.dt,
                                solver.cvodes_options()))  # fmt: skip

    def _wire(self, outputs: ca.Function) -> None:
        """Build :attr:`step_inputs`, :attr:`outputs` and what :meth:`_use` chains around the
        integrator from ``outputs`` ``(s, q) -> out``, the B runs' sample-time outputs as
        ``(rows, B)`` matrices (``out1.map(B)`` on the VM, its C loop once compiled)."""
        lay, B = self.layout, self.batch_size
        S = ca.MX.sym("S", lay.n_s * B)
        Q = ca.MX.sym("Q", lay.n_q * B)
        Sr = ca.reshape(S, lay.n_s, B)
        Qr = ca.reshape(Q, lay.n_q, B)
        O = outputs(Sr, Qr)
        qs, os_ = lay.q_slices(), lay.out_slices()
        p_ode = ca.vertcat(
            Qr[qs["omega"], :],
            O[os_["y_rec"], :],
            Qr[qs["xi"], :],
            Qr[qs["du"], :],
            Qr[qs["replace"], :],
        )
        x0 = ca.vertcat(Sr, Qr[qs["theta"], :], ca.MX.zeros(1, B))
        # what the integrator starts from, for the diagnosis of a failing step
        self.step_inputs = ca.Function(
            "loop_step_inputs", [S, Q], [ca.vec(x0), ca.vec(p_ode)], ["S", "Q"], ["X0", "P"]
        )
        self._symbols = (S, Q, ca.vec(x0), ca.vec(p_ode), O)
        self.outputs = ca.Function("loop_outputs", [S, Q], [ca.vec(O)], ["S", "Q"], ["OUT"])

    def _use(self, integrator: ca.Function) -> None:
        """Chain ``integrator`` (one sample step of the stacked ODE) into :attr:`step`."""
        S, Q, x0, p_ode, O = self._symbols
        lay, B = self.layout, self.batch_size
        self.integrator = integrator
        xf = ca.reshape(integrator(x0=x0, p=p_ode)["xf"], lay.n_int, B)
        S_next = ca.vec(xf[: lay.n_s, :])
        # The accumulator integrates the step's *mean* residual energy (scale of g, not of
        # g dt), so that atol is an absolute tolerance on g; times dt it is the increment.
        OUT = ca.vec(ca.vertcat(self.dt * xf[lay.n_int - 1, :], O))
        self.step = ca.Function(
            "loop_step_io", [S, Q], [S_next, OUT], ["S", "Q"], ["S_next", "OUT"]
        )
        self._runs.clear()
        self._buffers.clear()

    def _compile(self) -> None:
        """Switch to CVODES on its right-hand side compiled to C in the disk cache (CasADi's
        ``jit`` writes into the working directory): the run's function in a loop over the
        runs, with its exact block-diagonal Jacobian (:mod:`._stacked`), and the sample-time
        outputs in a loop too (on the VM they were a tenth of the time at B = 64); the same
        numbers bit for bit; kept on the VM without a compiler (docs/simulation.md)."""
        lay, B = self.layout, self.batch_size
        dae, jac = stacked_dae(self._ode1, B)
        s, q = ca.MX.sym("s", lay.n_s, B), ca.MX.sym("q", lay.n_q, B)
        outs = ca.Function("loop_outputs_c", [s, q], [self._out1.map(B)(s, q)])
        rhs_c = _compiled.compile_function(dae, extra=[jac])
        outs_c = _compiled.compile_function(outs)
        for compiled in (rhs_c, outs_c):
            if compiled.backend != "c":
                self.backend_note = f"virtual machine: {compiled.note}"
                return
        self._wire(outs_c.function)
        opts = self.solver.cvodes_options()
        self._use(ca.integrator("loop_step", "cvodes", rhs_c.function, 0.0, self.dt, opts))
        self.backend, self.backend_note = "c", f"right-hand side compiled: {rhs_c.note}"

    def run(self, n_steps: int) -> ca.Function:
        """``mapaccum`` of the step over ``n_steps`` steps (built once per length)."""
        if n_steps not in self._runs:
            if len(self._runs) >= _MAX_RUN_LENGTHS:  # chunk remainders vary with the horizon
                self._runs.pop(next(iter(self._runs)))
            self._runs[n_steps] = self.step.mapaccum(f"loop_run_{n_steps}", n_steps)
        return self._runs[n_steps]

    def _buffer(self, n_steps: int) -> tuple[Any, Any]:
        """``Function.buffer()`` of :meth:`run` for ``n_steps``, built once and kept: building
        one allocates and initialises the integrator's memory (CVODES, its work vector): with
        the dense Jacobian work of the earlier compiled right-hand side 0.4 / 3.2 / 39 ms per
        call at B = 16 / 64 / 128, up to a fifth of a call at B = 64.
        Kept with the Function it belongs to: a new :meth:`run` Function gets a new one."""
        fun = self.run(n_steps)
        kept = self._buffers.get(n_steps)
        if kept is None or kept[0] is not fun:
            if kept is None and len(self._buffers) >= _MAX_BUFFERS:
                self._buffers.popitem(last=False)
            kept = (fun, *fun.buffer())
            self._buffers[n_steps] = kept
        self._buffers.move_to_end(n_steps)
        return kept[1], kept[2]

    def advance(self, S: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Steps from states ``S`` ``(B, n_s)`` with inputs ``Q`` ``(B, L, n_q)`` in one
        ``mapaccum`` call through a kept ``Function.buffer()`` (numpy memory, no DM).

        Returns the states after each step ``(B, L, n_s)`` and the step outputs
        ``(B, L, 1 + n_out)`` (views of time-major buffers: ``(L, B, rows)`` C-order is the
        stacked state's column-major ``(B rows, L)``).  Raises RuntimeError when CVODES fails
        (the caller locates the step)."""
        B, L = self.batch_size, Q.shape[1]
        lay = self.layout
        q = np.ascontiguousarray(Q.transpose(1, 0, 2), dtype=np.float64)
        s = np.ascontiguousarray(S, dtype=np.float64)
        traj = np.empty((L, B, lay.n_s))
        out = np.empty((L, B, 1 + lay.n_out))
        with self._lock:
            buf, run = self._buffer(L)
            _compiled.bind(buf, [s, q], [traj, out])
            try:
                run()
            except RuntimeError:
                self._buffers.pop(L, None)  # a fresh one after a failure
                raise
        self._work += B * L
        if self.backend == "vm" and self._work >= JIT_AFTER_RUN_STEPS and not self._tried:
            self._tried = True
            self._compile()
        return traj.transpose(1, 0, 2), out.transpose(1, 0, 2)

    def substep(self, h: float) -> ca.Function:
        """The stacked loop ODE integrated over ``h`` seconds from ``(X0, P)`` of
        :attr:`step_inputs` (same CVODES settings); used to locate a failure in a step."""
        if h not in self._substeps:
            self._substeps[h] = ca.integrator(
                "loop_substep", "cvodes", self._dae, 0.0, h, self.solver.cvodes_options()
            )
        return self._substeps[h]


def as_blocks(stacked: Any, batch_size: int) -> FloatArray:
    """A stacked ``(B rows, T)`` CasADi result (run-major rows) -> ``(B, rows, T)``."""
    arr = np.asarray(stacked, dtype=np.float64)
    return arr.reshape(batch_size, arr.shape[0] // batch_size, *arr.shape[1:])


def solver_settings(
    rtol: float, atol: float, method: str, options: Mapping[str, Any] | None
) -> SolverSettings:
    """Build :class:`SolverSettings`, pulling ``max_num_steps`` out of the extra options."""
    if options is not None and not isinstance(options, Mapping):
        raise InvalidInputError(
            "solver_options must be a mapping of CVODES option names to values or None; got "
            f"{type(options).__name__}"
        )
    extra = dict(options or {})
    max_steps = check_int("solver_options['max_num_steps']", extra.pop("max_num_steps", 10000))
    return SolverSettings(
        rtol=float(rtol),
        atol=float(atol),
        method=method,
        max_num_steps=max_steps,
        extra=tuple(sorted(extra.items())),
    )
