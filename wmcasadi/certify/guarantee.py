r"""Certified detection of a replay attack: Theorem 1's lower bound g_a (issue 10, item 6).

Proposition 3 certifies, for the observer under replay (eq. observer_with_water), the
dissipation inequality ``d/dt(-delta' Q delta) <= -beta ||delta xi||^2 + ||delta yhat||^2``
between the attacked observer and its own recording (the replayed samples are common to
both, so they drop out). Theorem 1 turns it into a lower bound of g under replay; the
corrected statement and its derivation for the sampled loop are in docs/guarantee.md and
:mod:`.guarantee_results`.

The bound is only useful if the storage ``-delta' Q delta`` at the start of each window is
small compared with ``beta E_xi``, while Proposition 3 alone maximises beta and leaves Q
free. :func:`detection_storage` therefore fixes ``beta = fraction * beta_max`` and
minimises the storage: ``lambda_max(-Q)``, or, given the certified box of xhat
(:func:`wmcasadi.box_invariance`), its maximum over ``delta = xhat(T) - xhat(0)`` in that
box (a convex quadratic, so the maximum is at a corner; linear in Q there).
"""

from __future__ import annotations

import functools
import itertools
import math
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray, check_positive
from ..exceptions import CertificateError, InvalidInputError
from ._ldi import ReachOptions
from ._polydata import PolytopeData
from ._vertex_lmi import vertex_psd
from .conditions import detection_system, lower_gain_condition
from .guarantee_results import DetectionGuarantee, DetectionStorage
from .lmi import MARGIN_TRIES, solve
from .verification import VERIFY_FRACTION, verify

if TYPE_CHECKING:
    from ..model.polytope import JacobianPolytope

__all__ = ["detection_guarantee", "detection_storage"]


def _corners(half: FloatArray) -> FloatArray:
    """Corners of the box ``|delta_i| <= 2 half_i`` (at most 2^12)."""
    if half.size > 12:
        raise InvalidInputError("the storage bound over a box needs n <= 12 states")
    return np.array(
        [2.0 * np.asarray(s) * half for s in itertools.product((-1, 1), repeat=half.size)]
    )


def detection_storage(
    poly: JacobianPolytope,
    gains: Any,
    *,
    beta_fraction: float = 0.9,
    xhat_half_width: Any = None,
    options: ReachOptions | None = None,
) -> DetectionStorage:
    """Proposition 3 at ``beta = beta_fraction * beta_max`` with the smallest storage.

    Parameters
    ----------
    poly : JacobianPolytope
        Polytope of the plant.
    gains : Gains
        K, L, G.
    beta_fraction : float
        In (0, 1]; 1 keeps the largest beta (and usually a large Q).
    xhat_half_width : array_like, shape (n,), optional
        Certified half-widths of xhat around its centre; the storage is then minimised over
        ``|delta_i| <= 2 half_i`` instead of the unit ball.
    options : ReachOptions, optional
        Margin, sampled states and solver.

    Raises
    ------
    CertificateError
        If no positive beta is certified (e.g. unstable zero dynamics,
        docs/certificates.md Sec. 5) or the check fails.
    """
    if not 0 < beta_fraction <= 1:
        raise InvalidInputError(f"beta_fraction must be in (0, 1]; got {beta_fraction!r}")
    opts = options or ReachOptions()
    s = PolytopeData(poly, opts.n_samples, opts.seed)
    p = poly.plant
    K, L, G = gains.K, gains.L, gains.G
    V, Bb, Cb, Db = detection_system(s.vertices, p.B, p.C, p.D, K, L, G)
    S = detection_system(s.samples, p.B, p.C, p.D, K, L, G)[0]
    corners = None if xhat_half_width is None else _corners(np.asarray(xhat_half_width, float))
    beta_max = _max_beta(V, Bb, Cb, Db, opts)
    if not beta_max > 0:
        raise CertificateError(
            "Proposition 3 certifies no beta > 0 for these gains (check the zero dynamics "
            "A_x - B D^-1 C and D G, docs/certificates.md Sec. 5): no detection guarantee"
        )
    beta = beta_fraction * beta_max
    for factor in MARGIN_TRIES:
        st = _storage_at(V, S, Bb, Cb, Db, beta, corners, factor * opts.margin, opts)
        if st is not None:
            return DetectionStorage(
                beta=beta,
                beta_max=beta_max,
                Q=st[0],
                storage_scale=float(np.linalg.eigvalsh(-st[0]).max()),
                verification=st[1],
            )
    raise CertificateError(f"no verified Proposition 3 storage at beta = {beta:.4g}")


def _storage_at(
    V: FloatArray,
    S: FloatArray,
    Bb: FloatArray,
    Cb: FloatArray,
    Db: FloatArray,
    beta: float,
    corners: FloatArray | None,
    mu: float,
    opts: ReachOptions,
) -> tuple[FloatArray, Any] | None:
    """Q of eq. LMI_L_minus at this beta with the smallest storage; None unless verified."""
    n = V.shape[1]
    Q, sv = cp.Variable((n, n), symmetric=True), cp.Variable()
    cons = vertex_psd(
        lambda A: lower_gain_condition(A, Bb, Cb, Db, Q, beta), V, mu * np.eye(n + Bb.shape[1])
    )
    cons.append(-Q >> mu * np.eye(n))
    if corners is None:
        cons.append(-Q << sv * np.eye(n))
    else:
        cons += [-cp.quad_form(c, Q) <= sv for c in corners]
    prob = cp.Problem(cp.Minimize(sv), cons)
    info = solve(prob, solver=opts.solver, solver_options=opts.solver_options)
    if not info.optimal or Q.value is None:
        return None
    Qv = 0.5 * (np.array(Q.value) + np.array(Q.value).T)
    chk = verify(
        functools.partial(_prop3, Bb=Bb, Cb=Cb, Db=Db, Q=Qv, beta=beta),
        V,
        S,
        margin=VERIFY_FRACTION * mu,
        constants={"-Q": -Qv},
        names=("Proposition 3 (eq. LMI_L_minus)",),
    )
    return (Qv, chk) if chk.passed else None


def _prop3(
    A: FloatArray, *, Bb: FloatArray, Cb: FloatArray, Db: FloatArray, Q: FloatArray, beta: float
) -> list[Any]:
    return [lower_gain_condition(A, Bb, Cb, Db, Q, beta)]


def _max_beta(
    V: FloatArray, Bb: FloatArray, Cb: FloatArray, Db: FloatArray, opts: ReachOptions
) -> float:
    """Largest beta of Proposition 3 with ``Q <= -margin I`` (only its value is used: the
    storage actually returned is solved and checked at a fraction of it)."""
    n, m = V.shape[1], Bb.shape[1]
    Q = cp.Variable((n, n), symmetric=True)
    beta = cp.Variable()
    cons = vertex_psd(
        lambda A: lower_gain_condition(A, Bb, Cb, Db, Q, beta), V, opts.margin * np.eye(n + m)
    )
    cons += [-Q >> opts.margin * np.eye(n), -Q << 1e4 * np.eye(n)]
    info = solve(
        cp.Problem(cp.Maximize(beta), cons), solver=opts.solver, solver_options=opts.solver_options
    )
    return float(beta.value) if info.optimal and beta.value is not None else math.nan


def detection_guarantee(
    poly: JacobianPolytope,
    gains: Any,
    threshold: Any,
    *,
    window: float,
    lag: float,
    healthy_bound: float | None = None,
    invariance: Any = None,
    watermark_rate: Any = 0.0,
    beta_fraction: float = 0.9,
    options: ReachOptions | None = None,
) -> DetectionGuarantee:
    """Theorem 1's certified lower bound of g under replay, and the guaranteed alarm.

    Parameters
    ----------
    poly : JacobianPolytope
        Polytope of the plant.
    gains : Gains
        K, L, G.
    threshold : float or ReachableThreshold
        The detector threshold vartheta (a :class:`ReachableThreshold` gives its value).
    window : float
        sigma of the detector.
    lag : float
        Replay lag T (the replay starts at T and repeats ``y(t - T)``).
    healthy_bound : float, optional
        Certified ``g_n >= g`` without attack; default: the threshold's value.
    invariance : BoxInvariance, optional
        Certified box of xhat; gives the design-time storage bound at T and shapes Q.
    watermark_rate : float or array_like
        Bound of ``|xi_i'|`` inside a step (0 for watermarks held per step).
    beta_fraction : float
        ``beta = fraction * beta_max`` (default 0.9); a smaller beta allows a smaller
        storage Q (:func:`detection_storage`). Compare ``required_energy()`` across
        fractions for the design-time statement.
    options : ReachOptions, optional
        Margin, sampled states and solver.

    Returns
    -------
    DetectionGuarantee
        ``.along(result)`` gives ``g_a(t)`` and the guaranteed alarm time of a run;
        ``.required_energy()`` and ``.guaranteed_delay(rate)`` the design-time statement.
    """
    theta = float(getattr(threshold, "threshold", threshold))
    check_positive("threshold", theta)
    g_n = theta if healthy_bound is None else check_positive("healthy_bound", healthy_bound)
    if g_n > theta:
        raise InvalidInputError(
            f"healthy_bound {g_n:.4g} exceeds the threshold {theta:.4g}: Corollary 1 needs "
            "g_n <= vartheta"
        )
    check_positive("window", window)
    check_positive("lag", lag)
    half = None
    if invariance is not None:
        half = 0.5 * (np.asarray(invariance.xhat_upper) - np.asarray(invariance.xhat_lower))
    rate = float(np.linalg.norm(np.atleast_1d(np.asarray(watermark_rate, dtype=float))))
    st = detection_storage(
        poly, gains, beta_fraction=beta_fraction, xhat_half_width=half, options=options
    )
    vbar = math.nan if half is None else float(max(-(c @ st.Q @ c) for c in _corners(half)))
    return DetectionGuarantee(
        storage=st,
        threshold=theta,
        healthy_bound=g_n,
        window=float(window),
        lag=float(lag),
        storage_bound=vbar,
        watermark_rate=rate,
        box_lower=np.asarray(poly.lower),
        box_upper=np.asarray(poly.upper),
    )
