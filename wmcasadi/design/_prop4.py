"""Proposition 4 (performance, alpha) pieces of the design algorithms.

* :func:`prop4_dual_matrix`: the printed ``P_s``-form at one vertex, linear in ``(P_s, K P_s, G)``.
* :func:`largest_multiple`: the largest ``s <= 1`` with ``G = s G0`` feasible, with K given
  (Algorithm 1) or free through ``Y = K P_s`` (initial design).
* :func:`ps_for` and :func:`p_form_start`: a certificate for fixed K, G in either form.

Solves here go through :func:`wmcasadi.certify.lmi.solve` directly: only the iterations of
the algorithms go through :mod:`._common` (its ``solve`` is what the benchmark replaces).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from ..certify._polydata import CERTIFICATE_NORM_BOUND
from ..certify._vertex_lmi import vertex_psd
from ..certify.conditions import (
    performance_condition_dual,
    performance_system,
    upper_gain_condition,
)
from ..certify.lmi import failure_reason, solve
from ..certify.verification import SolveInfo
from ..exceptions import InfeasibleDesignError
from ._bounds_lmi import controller_bounds_dual, controller_disk_fixed
from ._common import DesignContext
from ._limits import Bounds

__all__ = ["Multiple", "largest_multiple", "p_form_start", "prop4_dual_matrix", "ps_for"]


def prop4_dual_matrix(
    A: FloatArray, plant: Any, Ps: Any, KPs: Any, G: Any, alpha: float, eps: float, output: str
) -> Any:
    """Proposition 4 in P_s-form at one vertex: the matrix ``M(A)``, required ``>= mu I``
    (size ``n + m + p``), affine in ``A`` (:func:`~wmcasadi.certify._vertex_lmi.vertex_psd`).

    ``KPs`` is ``K @ Ps`` for a fixed K or the variable ``Y = K P_s`` (initial design); ``G``
    may be a number, ``scale * G0`` or a variable. Linear in ``(P_s, K P_s, G)``.
    """
    B, C, D = plant.B, plant.C, plant.D
    p, m = D.shape
    CPs = C @ Ps - D @ KPs if output == "paper" else C @ Ps
    Dcl = D @ G if output == "paper" else np.zeros((p, m))
    return performance_condition_dual(A @ Ps - B @ KPs, B @ G, CPs, Dcl, Ps, alpha, eps)


@dataclass(frozen=True)
class Multiple:
    """Outcome of :func:`largest_multiple`.

    ``scale`` is None unless the solve was optimal with ``scale > 1e-9``; ``K`` is the
    given K, or ``Y P_s^-1`` when K was free.
    """

    info: SolveInfo
    scale: float | None
    Ps: FloatArray | None
    K: FloatArray | None

    @property
    def reduced(self) -> bool:
        """True if G0 had to be scaled down."""
        return self.scale is not None and self.scale < 1.0 - 1e-6

    def gain(self, G0: FloatArray) -> FloatArray:
        """The watermark gain used: ``scale G0``, or G0 if the scale is 1 (to 1e-6)."""
        return G0 * self.scale if self.reduced and self.scale is not None else G0

    def note(self, alpha: float, bounds: Bounds | None = None) -> str:
        """The result-message prefix when G0 was scaled down (alpha, G_max in the user's
        units)."""
        if not self.reduced:
            return ""
        g = "" if bounds is None or bounds.G_max is None else f" and G_max = {bounds.G_max:g}"
        return f"G_init scaled by {self.scale:.6g} to meet alpha = {alpha:g}{g}; "


def largest_multiple(
    ctx: DesignContext,
    G0: FloatArray,
    K: FloatArray | None = None,
    bounds: Bounds | None = None,
) -> Multiple:
    """The largest ``s`` in [0, 1] with Proposition 4 (P_s-form) feasible for ``G = s G0``.

    With ``K`` given the LMI is in ``(P_s, s)``; with ``K=None`` also in ``Y = K P_s`` and
    ``K = Y P_s^-1`` (under the paper's reading ``alpha >= lambda_max(G'D'DG)`` is necessary,
    so a large G0 must shrink). ``bounds`` (design units) adds ``s ||G0|| <= G_max / peak``
    and, with K free, the speed disk and ``K_max`` (:func:`controller_bounds_dual`).
    """
    data = ctx.data
    n, m, p = ctx.dims()
    Ps = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n)) if K is None else None
    scale = cp.Variable()
    KPs = Y if Y is not None else K @ Ps
    cons = [Ps >> ctx.margin * np.eye(n), scale <= 1.0, scale >= 0.0]
    if bounds is not None:
        g0 = float(np.linalg.norm(G0, 2))
        if bounds.G_norm_max is not None and g0 > 0:
            cons.append(scale * g0 <= bounds.G_norm_max)
        if Y is not None:
            cons += controller_bounds_dual(data.vertices, data.plant.B, Ps, Y, bounds, ctx.margin)
    cons += vertex_psd(
        lambda A: prop4_dual_matrix(
            A, data.plant, Ps, KPs, G0 * scale, ctx.alpha_d, ctx.eps, ctx.output
        ),
        data.vertices,
        ctx.margin * np.eye(n + m + p),
    )
    problem = cp.Problem(cp.Maximize(scale), cons)
    info = solve(problem, solver=ctx.solver, solver_options=ctx.solver_options)
    if not info.optimal or scale.value is None or float(scale.value) <= 1e-9:
        return Multiple(info, None, None, None)
    Ps_v = np.asarray(Ps.value)
    K_v = K if Y is None else np.asarray(Y.value) @ np.linalg.inv(Ps_v)
    return Multiple(info, float(scale.value), Ps_v, K_v)


def ps_for(ctx: DesignContext, K: FloatArray, G: FloatArray) -> FloatArray:
    """A P_s of Proposition 4 for fixed K, G (interior: the design margin on every vertex)."""
    data = ctx.data
    n = data.plant.n_states
    Ps = cp.Variable((n, n), symmetric=True)
    cons = [Ps >> ctx.margin * np.eye(n)]
    p, m = data.plant.D.shape
    cons += vertex_psd(
        lambda A: prop4_dual_matrix(A, data.plant, Ps, K @ Ps, G, ctx.alpha_d, ctx.eps, ctx.output),
        data.vertices,
        ctx.margin * np.eye(n + m + p),
    )
    problem = cp.Problem(cp.Minimize(0), cons)
    info = solve(problem, solver=ctx.solver, solver_options=ctx.solver_options)
    if not info.optimal or Ps.value is None:
        raise InfeasibleDesignError(
            f"Proposition 4 became infeasible at the scaled G ({info.status})"
        )
    return np.asarray(Ps.value)


def p_form_start(ctx: DesignContext, K: FloatArray, G: FloatArray) -> FloatArray:
    """P of Proposition 4 in P-form at the target alpha with the design margin (the form
    Algorithm 2 iterates on), for fixed K, G; the smallest trace. With a speed bound, P also
    certifies the disk of ``A_v - B K`` (the form Algorithm 2 keeps)."""
    data = ctx.data
    n, m, _ = ctx.dims()
    B, C, D = data.plant.B, data.plant.C, data.plant.D
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> ctx.margin * np.eye(n), P << CERTIFICATE_NORM_BOUND * np.eye(n)]

    def M(A: FloatArray) -> Any:
        Ab, Bb, Cb, Db = performance_system(A, B, C, D, K, G, output=ctx.output)
        return upper_gain_condition(Ab, Bb, Cb, Db, P, ctx.alpha_d, ctx.eps)

    cons += vertex_psd(M, data.vertices, ctx.margin * np.eye(n + m))
    w = ctx.bounds.omega_max
    if w is not None:
        cons += controller_disk_fixed(data.vertices, B, K, P, w, ctx.margin)
    problem = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    info = solve(problem, solver=ctx.solver, solver_options=ctx.solver_options)
    if not info.optimal or P.value is None:
        raise InfeasibleDesignError(
            f"Proposition 4 (P-form) at the start of Algorithm 2 is {failure_reason(info)}"
            + (
                f" with the speed disk omega_max = {w:.4g}; raise omega_max"
                if w is not None
                else ""
            )
            + "; raise alpha or lower G_init"
        )
    return np.asarray(P.value)
