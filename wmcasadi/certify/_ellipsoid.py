r"""Invariant ellipsoids of a polytopic linear differential inclusion under peak-bounded inputs.

For ``z' = A(t) z + sum_j E_j w_j`` with ``A(t)`` in the hull of the vertices and
``|w_j| <= bar_j``, write ``w_j = bar_j s_j``, ``|s_j| <= 1``, and scale ``zeta = z / scale``.
If, for a decay rate ``a > 0`` and one S-procedure multiplier ``mu_j >= 0`` per channel,

.. math::
    \begin{bmatrix} A_v^\top P + P A_v + a P & P E_s \\ E_s^\top P & -\mathrm{diag}(\mu)
    \end{bmatrix} \preceq 0 \quad\text{at every vertex } A_v,

(``E_s = E diag(bar) / scale``), then ``V = zeta' P zeta`` obeys
``V' <= -a V + sum_j mu_j s_j^2 <= -a V + sum_j mu_j`` and hence
``V(t) <= max(V(0), sum_j mu_j / a) =: level`` for all t (docs/threshold.md, eq. (R5)).
The solver is asked for ``sum_j mu_j <= a`` and ``V(z0) <= 1``; the certified ``level`` is
recomputed from the numbers, so a solver that ends slightly outside still gives a sound
set. A linear functional then obeys ``|F z| <= scale sqrt(level F P^-1 F')``.

The decay rate is found by a grid and a golden-section search on ``log a``; each LMI is a
DPP-compiled cvxpy problem with ``a`` as a Parameter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from ._blocks import bmat, symmetrize, tr
from ._polydata import spectral_abscissa
from ._vertex_lmi import vertex_psd
from .lmi import MARGIN_TRIES, solve
from .reach_results import EllipsoidCertificate
from .verification import VERIFY_FRACTION, verify

__all__ = ["invariant_ellipsoid", "ellipsoid_condition"]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def ellipsoid_condition(A: Any, P: Any, Es: FloatArray, mu: Any, a: Any) -> Any:
    r"""Invariance condition of the module docstring in the normal form ``M >= 0``."""
    M11 = tr(A) @ P + P @ A + a * P
    M12 = P @ Es
    M22 = -cp.diag(mu) if isinstance(mu, cp.Expression) else -np.diag(mu)
    return symmetrize(-bmat([[M11, M12], [tr(M12), M22]]))


def invariant_ellipsoid(
    vertices: FloatArray,
    samples: FloatArray,
    E: FloatArray,
    bars: FloatArray,
    functionals: Sequence[FloatArray],
    weights: Sequence[float],
    z0s: Sequence[FloatArray],
    *,
    margin: float,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    n_grid: int = 8,
    n_golden: int = 7,
    a_hint: float | None = None,
) -> EllipsoidCertificate | None:
    """Smallest verified invariant ellipsoid for a weighted sum of squared functional bounds.

    Parameters
    ----------
    vertices, samples : ndarray, shape (N, d, d)
        Closed-loop matrices at the vertices and at sampled exact Jacobians.
    E : ndarray, shape (d, k)
        Channel input matrix; ``bars`` (k,) their peak bounds (zero columns are dropped).
    functionals : sequence of (N_i, d) arrays
        Rows ``F``; ``t_i >= F P^-1 F'`` for every row of functional i is imposed.
    weights : sequence of float
        Objective ``sum_i w_i t_i``.
    z0s : sequence of (d,) arrays
        Initial states the set must contain.
    margin : float
        Requested strictness of the invariance LMI (checked at ``margin / 10``).
    n_grid, n_golden : int
        Points of the log-spaced grid of decay rates in ``(0, a_max)``, ``a_max`` the
        necessary bound ``-2 max_v max Re eig(A_v)``, and golden-section steps around the best.
    a_hint : float, optional
        A good decay rate (e.g. of a neighbouring problem): the grid is then 3 points in
        ``[0.7 a_hint, 1.4 a_hint]``.

    Returns
    -------
    EllipsoidCertificate or None
        None when no decay rate gives a verified certificate.
    """
    keep = np.asarray(bars) > 0
    scale = max(float(np.max(bars, initial=0.0)), *(float(np.abs(z).max()) for z in z0s), 1e-300)
    Es = E[:, keep] * (np.asarray(bars)[keep] / scale)
    a_max = float(-2.0 * spectral_abscissa(vertices).max())
    if a_max <= 0 or Es.shape[1] == 0:
        return None
    lmi = _EllipsoidLMI(vertices, Es, functionals, weights, [z / scale for z in z0s if np.any(z)])
    results: dict[float, tuple[float, Any]] = {}

    def value(log_a: float) -> float:
        results[log_a] = lmi.solve(float(np.exp(log_a)), margin, solver, solver_options)
        return results[log_a][0]

    if a_hint is not None and 0 < a_hint < a_max:
        grid = np.log(np.clip(a_hint * np.geomspace(0.7, 1.4, 3), None, 0.95 * a_max))
    else:
        grid = np.log(a_max * np.geomspace(1e-3, 0.95, n_grid))
    vals = [value(x) for x in grid]
    i = int(np.argmin(vals))
    if np.isfinite(vals[i]):
        steps = n_golden if a_hint is None else max(n_golden - 2, 3)
        _golden(value, grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)], steps)
    return _first_verified(results, lmi, vertices, samples, Es, bars, z0s, scale, margin,
                           solver, solver_options)  # fmt: skip


def _first_verified(
    results: dict[float, tuple[float, Any]],
    lmi: _EllipsoidLMI,
    vertices: FloatArray,
    samples: FloatArray,
    Es: FloatArray,
    bars: FloatArray,
    z0s: Sequence[FloatArray],
    scale: float,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> EllipsoidCertificate | None:
    """The best of the three best decay rates whose solution passes the independent check,
    re-solved with the margin raised 10x and 100x when the check fails."""
    ranked = [x for x in sorted(results, key=lambda x: results[x][0]) if results[x][1] is not None]
    for log_a in ranked[:3]:
        for factor in MARGIN_TRIES:
            sol = results[log_a][1]
            if factor != 1.0:
                sol = lmi.solve(float(np.exp(log_a)), factor * margin, solver, solver_options)[1]
            if sol is None:
                break
            cert = _certify(sol, vertices, samples, Es, bars, z0s, scale, factor * margin,
                            len(results))  # fmt: skip
            if cert is not None:
                return cert
    return None


class _EllipsoidLMI:
    """The DPP-compiled problem of :func:`invariant_ellipsoid` (a and the margin are
    Parameters)."""

    def __init__(
        self,
        vertices: FloatArray,
        Es: FloatArray,
        functionals: Sequence[FloatArray],
        weights: Sequence[float],
        z0s: Sequence[FloatArray],
    ) -> None:
        d, k = Es.shape
        self.P = cp.Variable((d, d), symmetric=True)
        self.mu = cp.Variable(k, nonneg=True)
        self.a = cp.Parameter(pos=True)
        self.margin = cp.Parameter(nonneg=True)
        ts = cp.Variable(len(functionals))
        P, mu, a, m = self.P, self.mu, self.a, self.margin
        # rows scaled to unit norm (t_i then O(state^2)): Clarabel's tolerances are relative,
        # and a large objective let it end "optimal" with LMI violations of 1e-4
        sc = [1.0 / max(float(np.abs(np.atleast_2d(F)).max()), 1e-300) for F in functionals]
        w = np.asarray(weights, dtype=np.float64) / np.square(sc)
        w = w / w.max()
        cons = vertex_psd(
            lambda A: ellipsoid_condition(A, P, Es, mu, a), vertices, m * np.eye(d + k)
        )
        cons += [P >> m * np.eye(d), cp.sum(mu) <= a]
        cons += [cp.quad_form(z, P) <= 1 for z in z0s]
        for i, F in enumerate(functionals):
            for row in np.atleast_2d(F) * sc[i]:
                t = cp.reshape(ts[i], (1, 1), order="C")
                cons.append(bmat([[P, row[:, None]], [row[None, :], t]]) >> 0)
        self.prob = cp.Problem(cp.Minimize(cp.sum(cp.multiply(w, ts))), cons)

    def solve(
        self, a: float, margin: float, solver: str, solver_options: Mapping[str, Any] | None
    ) -> tuple[float, Any]:
        """(objective, (P, mu, a)) or (inf, None)."""
        self.a.value, self.margin.value = a, margin
        info = solve(self.prob, solver=solver, solver_options=solver_options)
        if not info.optimal or self.P.value is None or self.prob.value is None:
            return np.inf, None
        return float(self.prob.value), (np.array(self.P.value), np.array(self.mu.value), a)


def _golden(fun: Any, lo: float, hi: float, iters: int) -> None:
    c, d = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    fc, fd = fun(c), fun(d)
    for _ in range(iters):
        if fc <= fd:
            hi, d, fd = d, c, fc
            c = hi - _GOLDEN * (hi - lo)
            fc = fun(c)
        else:
            lo, c, fc = c, d, fd
            d = lo + _GOLDEN * (hi - lo)
            fd = fun(d)


def _certify(
    sol: tuple[FloatArray, FloatArray, float],
    vertices: FloatArray,
    samples: FloatArray,
    Es: FloatArray,
    bars: FloatArray,
    z0s: Sequence[FloatArray],
    scale: float,
    margin: float,
    solves: int,
) -> EllipsoidCertificate | None:
    """Independent check of one solution; the level is recomputed from its numbers."""
    Pv, muv, av = sol
    Pv = 0.5 * (Pv + Pv.T)
    muv = np.maximum(muv, 0.0)
    chk = verify(
        lambda A: [ellipsoid_condition(A, Pv, Es, muv, av)],
        vertices,
        samples,
        margin=VERIFY_FRACTION * margin,
        constants={"P": Pv},
        names=("invariant ellipsoid",),
    )
    if not chk.passed:
        return None
    v0 = [float((z / scale) @ Pv @ (z / scale)) for z in z0s]
    level = max([float(muv.sum()) / av, *v0])
    return EllipsoidCertificate(
        P=Pv,
        a=av,
        mu=muv,
        level=level,
        scale=scale,
        bars=np.asarray(bars, dtype=np.float64),
        verification=chk,
        solves=solves,
    )
