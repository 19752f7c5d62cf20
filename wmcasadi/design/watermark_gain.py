"""Algorithm 1: the watermark gain G for fixed K, L, with Proposition 5's iterative LMI.

Each iteration maximises beta subject to Proposition 4 (P_s-form, linear in (P_s, G) for a
fixed K) and Proposition 5 linearised at the previous (Q0, G0) (``docs/codesign.md``,
Section 2). Every iterate is verified against the original conditions (:mod:`.check`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray, as_matrix, check_positive
from ..certify._blocks import symmetrize
from ..certify._format import distinct
from ..certify._polydata import CERTIFICATE_NORM_BOUND
from ..certify._vertex_lmi import vertex_psds
from ..certify.conditions import detection_system
from ..certify.incremental import detection_gain_on
from ..certify.lmi import failure_reason, is_infeasible
from ..certify.rates import rates_on
from ..certify.verification import SolveInfo, Verification
from ..exceptions import InfeasibleDesignError, InvalidInputError
from ._bounds_lmi import gain_bound_G
from ._ccp import he
from ._common import (
    DesignContext,
    Iterate,
    check_iterations,
    check_real,
    design_notes,
    design_result,
    gain_matrix,
    iterate,
    norm_bound,
    shortfall,
    solve_verified,
    warn_notes,
)
from ._limits import BOUND_RTOL, fastest_modes, limits_checks
from ._method import prepare
from ._prop4 import largest_multiple, prop4_dual_matrix, ps_for
from .check import verify_design
from .result import DesignResult, IterationRecord

if TYPE_CHECKING:
    from ..model.polytope import JacobianPolytope

__all__ = ["design_watermark_gain"]


def design_watermark_gain(
    poly: JacobianPolytope,
    K: Any,
    L: Any,
    *,
    alpha: float,
    iterations: int = 30,
    beta0: float | None = None,
    G_init: Any = 1.0,
    eps: float = 1e-3,
    eps1: float | None = None,
    output: str | None = None,
    method: str | None = None,
    dt: float | None = None,
    omega_max: float | None = None,
    G_max: float | None = None,
    watermark_peak: float = 1.0,
    tol: float = 1e-7,
    prox: float = 1e-4,
    margin: float | None = None,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> DesignResult:
    """Algorithm 1: the watermark gain G for fixed K, L (Proposition 5's iterative LMI).

    Each iteration maximises beta subject to Proposition 4 (P_s-form, linear in (P_s, G) for
    a fixed K) and Proposition 5 linearised at the previous (Q0, G0); the previous iterate is
    feasible (ERRATA 7), so beta_i never decreases. Parameters not listed below are as in
    :func:`wmcasadi.codesign`.

    Parameters
    ----------
    K, L : array_like
        Fixed controller (m, n) and observer (n, p) gains.
    eps1 : float, optional
        Observer rate to report (> 0, at most the largest certified rate of L); default: that
        largest rate, from :func:`wmcasadi.contraction_rates`.
    prox : float
        Weight (>= 0) of the proximal term that makes each optimum unique.
    method, dt, omega_max, G_max, watermark_peak
        As in :func:`wmcasadi.codesign`. K, L are given, so the speed bound is a check of
        their modes at the vertices and sampled Jacobians; ``G_max`` bounds every G. The
        practical method differs here only by the preflight's beta0 and margin.

    Raises
    ------
    InvalidInputError
        If an argument has the wrong type or value; the message names it.
    InfeasibleDesignError
        If the start (G_init, or its largest feasible multiple) certifies less than ``beta0``,
        or the given K, L have a mode faster than ``omega_max`` (the message names it).
    """
    ctx, st = prepare(
        poly,
        alpha=alpha,
        eps=eps,
        method=method,
        output=output,
        given={"beta0": beta0, "margin": margin},
        bounds=dict(dt=dt, omega_max=omega_max, G_max=G_max, watermark_peak=watermark_peak),
        n_samples=n_samples, seed=seed, solver=solver, solver_options=solver_options,
    )  # fmt: skip
    n, m, p = ctx.dims()
    K_ = as_matrix("K", K, (m, n))
    L_ = ctx.units.observer_in(as_matrix("L", L, (n, p)))
    G0 = gain_matrix("G_init", G_init, m)
    loop = _Loop(
        check_iterations(iterations),
        st["beta0"],
        check_real("tol", tol),
        check_positive("prox", prox, strict=False),
        progress,
        st.method,
        st.notes,
    )
    _check_speed(ctx, K_, L_)
    return warn_notes(ctx.units.finish(_algorithm1(ctx, K_, L_, G0, eps1, loop)))


@dataclass(frozen=True)
class _Loop:
    """Checked options of the iteration (user units)."""

    iterations: int
    beta0: float
    tol: float
    prox: float
    progress: bool
    method: str = "paper"
    notes: tuple[str, ...] = ()


def _check_speed(ctx: DesignContext, K: FloatArray, L: FloatArray) -> None:
    """Refuse given K, L with a mode faster than omega_max (they are not designed here)."""
    w = ctx.bounds.omega_max
    if w is None:
        return
    p = ctx.data.plant
    As = np.concatenate([np.asarray(ctx.data.vertices), np.asarray(ctx.data.samples)])
    fast = fastest_modes(As, p.B, p.C, K, L)
    bad = {k: v for k, v in fast.items() if v > w * (1 + BOUND_RTOL)}
    if bad:
        what = ", ".join(
            f"max |eig(A - {'B K' if k == 'controller' else 'L C'})| = {v:.4g}"
            for k, v in bad.items()
        )
        raise InfeasibleDesignError(
            f"the given K, L are too fast for the speed bound: {what} > "
            f"{ctx.bounds.value('omega_max')} on the box; Algorithm 1 keeps K and L, so "
            "design them with the bound (wmcasadi.codesign(..., dt=...)), or raise omega_max"
        )


def _algorithm1(
    ctx: DesignContext,
    K: FloatArray,
    L: FloatArray,
    G0: FloatArray,
    eps1: float | None,
    loop: _Loop,
) -> DesignResult:
    """Algorithm 1 on an already sampled polytope, in the design's units."""
    eps1_v, R_obs = _observer_rate(ctx, K, L, eps1)
    problem = _Prop5(ctx, K, L, R_obs, eps1_v, loop.prox)
    start, note = _start(ctx, K, L, G0, R_obs, eps1_v)
    problem.bound.value = norm_bound(start.Q, start.matrices["P_s"])
    if start.beta < ctx.units.gain_in(loop.beta0):
        raise InfeasibleDesignError(
            shortfall("the starting point", ctx.units.gain_out(start.beta), loop.beta0)
            + "; lower beta0 or start from another G_init, K, L"
        )
    if not start.passed:
        raise InfeasibleDesignError("the starting point of Algorithm 1 failed its check")
    history = [IterationRecord.of(0, start.beta, start.G, start.checks)]
    final, history, message = iterate(
        problem.step,
        start,
        history,
        iterations=loop.iterations,
        tol=loop.tol,
        progress=loop.progress,
        label="Algorithm 1",
        units=ctx.units,
    )
    return design_result(
        ctx,
        "design_watermark_gain",
        final,
        name="algorithm1",
        eps1=eps1_v,
        history=history,
        message=note + message,
        options=dict(
            method=loop.method,
            alpha=ctx.alpha,
            iterations=loop.iterations,
            beta0=loop.beta0,
            G_init=G0,
            eps=ctx.eps,
            output=ctx.output,
            tol=loop.tol,
            margin=ctx.margin,
            solver=ctx.solver,
            n_samples=ctx.data.n_samples,
            seed=ctx.data.seed,
            bounds=ctx.bounds.to_options(),
            notes=[*loop.notes, *design_notes(ctx, final)],
        ),
    )


def _observer_rate(
    ctx: DesignContext, K: FloatArray, L: FloatArray, eps1: float | None
) -> tuple[float, FloatArray]:
    """The reported observer rate and its Lemma 3 certificate R for the fixed K, L."""
    rates = rates_on(
        ctx.data, K=K, L=L, margin=ctx.margin, solver=ctx.solver, solver_options=ctx.solver_options
    )
    if not rates.success or rates.R is None:
        raise InfeasibleDesignError(f"K, L do not satisfy Lemma 3: {rates.message}")
    largest = float(rates.eps1 or 0.0)
    eps1_v = check_positive("eps1", eps1) if eps1 is not None else largest
    if eps1_v > largest:
        e, top = distinct(eps1_v, largest)
        raise InvalidInputError(
            f"eps1 = {e} exceeds the largest certified rate {top} of this L (Lemma 3); leave "
            "eps1=None to use it"
        )
    return eps1_v, rates.R


def _start(
    ctx: DesignContext,
    K: FloatArray,
    L: FloatArray,
    G0: FloatArray,
    R: FloatArray,
    eps1: float,
) -> tuple[Iterate, str]:
    """Largest feasible multiple of G0 under Proposition 4, then Q and beta (Proposition 3);
    the iterate with its checks, and the message prefix if G0 was scaled down."""
    mult = largest_multiple(ctx, G0, K, bounds=ctx.bounds_d)
    if mult.scale is None or mult.Ps is None:
        hint = f": increase alpha (now {ctx.alpha:g}) or redesign K"
        raise InfeasibleDesignError(
            f"Proposition 4 with this K is {failure_reason(mult.info)} for every multiple of "
            "G_init" + (hint if is_infeasible(mult.info) else "")
        )
    G = mult.gain(G0)
    # re-solve P_s at the chosen G so it is interior
    Ps = ps_for(ctx, K, G) if mult.reduced else mult.Ps
    cert = detection_gain_on(
        ctx.data, K, L, G, margin=ctx.margin, solver=ctx.solver, solver_options=ctx.solver_options
    )
    if not cert.success:
        raise InfeasibleDesignError(
            f"Proposition 3 has no certificate at the start: {cert.message}"
        )
    mats = {"Q": cert.matrices["Q"], "P_s": Ps, "R": R}
    checks = _checks(ctx, K, L, G, mats, cert.value, eps1, ctx.margin)
    return Iterate(K, L, G, cert.value, mats, checks), mult.note(ctx.alpha, ctx.bounds)


def _checks(
    ctx: DesignContext,
    K: FloatArray,
    L: FloatArray,
    G: FloatArray,
    mats: dict[str, FloatArray],
    beta: float,
    eps1: float,
    margin: float,
) -> dict[str, Verification]:
    """The original conditions (P_s-form, the observer's own R) and the bounds (the modes of
    the given K, L and ``G_max``; no disk certificate: K, L are given), design units."""
    checks = verify_design(
        ctx.data,
        K=K,
        L=L,
        G=G,
        beta=beta,
        alpha=ctx.alpha_d,
        eps=ctx.eps,
        eps1=eps1,
        output=ctx.output,
        Q=mats["Q"],
        R=mats["R"],
        margin=margin,
        Ps=mats["P_s"],
    )
    checks.update(limits_checks(ctx.data, K, L, G, ctx.bounds_d, margin))
    return checks


class _Prop5:
    """Proposition 5 linearised at (Q0, G0) with Proposition 4 (P_s-form), compiled once (DPP):
    variables ``(Q, G, beta, P_s)``; the previous iterate enters through Parameters."""

    def __init__(
        self,
        ctx: DesignContext,
        K: FloatArray,
        L: FloatArray,
        R: FloatArray,
        eps1: float,
        prox: float,
    ) -> None:
        self.ctx, self.K, self.L, self.R, self.eps1 = ctx, K, L, R, eps1
        data = ctx.data
        n, m, _ = ctx.dims()
        B, C, D = data.plant.B, data.plant.C, data.plant.D
        self.Q = Q = cp.Variable((n, n), symmetric=True)
        self.Gv = Gv = cp.Variable((m, m))
        self.beta = beta = cp.Variable()
        self.Ps = Ps = cp.Variable((n, n), symmetric=True)
        self.Q0 = Q0 = cp.Parameter((n, n), symmetric=True)
        self.Q0Q0 = cp.Parameter((n, n), symmetric=True)
        Bl = B - L @ D
        self.Mw = Bl.T @ Bl + D.T @ D  # Proposition 5's M = (B - LD)'(B - LD) + D'D
        self.MG0, self.G0MG0 = cp.Parameter((m, m)), cp.Parameter((m, m), symmetric=True)
        Cb = C - D @ K
        self.bound = cp.Parameter(pos=True, value=CERTIFICATE_NORM_BOUND)
        self.mu = mu = cp.Parameter(nonneg=True, value=ctx.margin)  # raised if a check fails
        cons = [-Q >> mu * np.eye(n), Ps >> mu * np.eye(n)]
        # keep the certificates bounded: the optimum is often approached as ||Q|| grows, which
        # the solver reports as "inaccurate" (a restriction, so every certificate stays sound)
        cons += [-Q << self.bound * np.eye(n), Ps << self.bound * np.eye(n)]

        def prop5(A: FloatArray) -> Any:
            Ab = detection_system(A, B, C, D, K, L, np.eye(m))[0]
            M11 = Q @ Q0 + Q0 @ Q - self.Q0Q0 + he(Q @ Ab) + Cb.T @ Cb - mu * np.eye(n)
            M22 = he(Gv.T @ self.MG0) - self.G0MG0 - beta * np.eye(m) - mu * np.eye(m)
            return symmetrize(
                cp.bmat(
                    [
                        [M11, Cb.T @ D @ Gv, -Q],
                        [(Cb.T @ D @ Gv).T, M22, (Bl @ Gv).T],
                        [-Q, Bl @ Gv, np.eye(n)],
                    ]
                )
            )

        def prop4(A: FloatArray) -> Any:
            return prop4_dual_matrix(
                A, data.plant, Ps, K @ Ps, Gv, ctx.alpha_d, ctx.eps, ctx.output
            )

        p = D.shape[0]
        # vertex by vertex, Proposition 5 then 4, at few vertices (certify._vertex_lmi)
        cons += vertex_psds([(prop5, 0.0), (prop4, mu * np.eye(n + m + p))], data.vertices)
        self.G_prev = cp.Parameter((m, m))
        # proximal term: makes each optimum unique (the plain LMI optimum is degenerate and
        # ends "inaccurate"); the previous iterate still scores beta_prev, so beta_i never drops
        objective = beta - prox * (cp.sum_squares(Q - Q0) + cp.sum_squares(Gv - self.G_prev))
        cons += gain_bound_G(Gv, ctx.bounds_d)
        self.problem = cp.Problem(cp.Maximize(objective), cons)

    def candidate(self, mu: float) -> Iterate:
        """The solution as an iterate, checked with the margin ``mu`` it was solved with."""
        Gn, Qn, Psn = np.asarray(self.Gv.value), np.asarray(self.Q.value), np.asarray(self.Ps.value)
        bn = float(np.asarray(self.beta.value))
        mats = {"Q": Qn, "P_s": Psn, "R": self.R}
        checks = _checks(self.ctx, self.K, self.L, Gn, mats, bn, self.eps1, mu)
        return Iterate(self.K, self.L, Gn, bn, mats, checks)

    def step(self, it: Iterate) -> tuple[Iterate, SolveInfo] | None:
        """One iteration from ``it``: linearise at (Q, G), solve (raising the margin if needed)."""
        Gc, Qc = it.G, it.Q
        self.Q0.value, self.Q0Q0.value = Qc, symmetrize(Qc @ Qc)
        self.MG0.value, self.G0MG0.value = self.Mw @ Gc, symmetrize(Gc.T @ self.Mw @ Gc)
        self.G_prev.value = Gc
        ctx = self.ctx
        return solve_verified(
            self.problem,
            self.beta,
            self.mu,
            ctx.margin,
            self.candidate,
            ctx.solver,
            ctx.solver_options,
        )
