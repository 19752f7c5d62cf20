"""What a design's stored matrices prove, recomputed in numpy: the re-verification of a file.

A design claims four numbers (beta, alpha, eps1, eps2) and stores the certificates that
prove them (Q, P or P_s, R). Each condition of :mod:`wmcasadi.design.check` is affine in
each of the numbers, ``M(t) = M(0) + t M_1``, with ``M_1`` semidefinite on a block (beta,
alpha: ``-/+ I`` on the input block; eps: ``-eps X`` on the state block). So, for fixed
matrices, the best number the certificate proves at one Jacobian is a Schur complement and a
generalised eigenvalue; over the polytope it is the worst one over the vertices and the
sampled exact Jacobians. A claimed number better than that, by more than ``CLAIM_RTOL``
relative, fails the re-verification. The margin is the verifier's, never the file's alone.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import FloatArray, check_positive
from ..certify.conditions import (
    detection_system,
    lower_gain_condition,
    performance_condition_dual,
    performance_system,
    rate_condition,
    upper_gain_condition,
)
from ..certify.verification import DEFAULT_MARGIN, VERIFY_FRACTION, Verification

if TYPE_CHECKING:
    from ..certify._polydata import PolytopeData
    from ..model.plant import Plant

#: A DesignResult (typed loosely: result.py imports this module).
DesignResult = Any

__all__ = ["CLAIM_RTOL", "claim_slack", "claims_check", "proven_numbers", "reverify_margin"]

#: A claimed number may exceed what its matrices prove by this much, relative (the proven
#: number is computed in floating point; the eigenvalue checks decide the rest).
CLAIM_RTOL = 1e-6

Condition = Callable[[FloatArray, float], FloatArray]


def reverify_margin(
    plant: Plant, options: Mapping[str, Any], requested: float | None = None
) -> float:
    """The margin of a re-verification: the verifier's, in the plant's output units.

    ``requested`` (a caller's choice, checked > 0 and finite) or else ``DEFAULT_MARGIN``
    times ``min(||[C, D]||_2^2, 1)`` (the design algorithms scale small outputs the same
    way, ``design/_units.py``), raised to the margin the design recorded if that is larger.
    A file can make the check stricter, never looser: the acceptance margin is then
    ``VERIFY_FRACTION`` times this, strictly positive.
    """
    if requested is not None:
        floor = check_positive("margin", requested)
    else:
        s2 = min(float(np.linalg.norm(np.hstack([plant.C, plant.D]), 2)) ** 2, 1.0)
        floor = DEFAULT_MARGIN * s2 if s2 > 0 else DEFAULT_MARGIN
    # verified_margin is the design's margin in the original output units (design/_units.py)
    recorded = options.get("verified_margin", options.get("margin"))
    extra = [float(recorded)] if _is_number(recorded) and np.isfinite(recorded) else []
    return max([floor, *extra])


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def sup_scalar(N: FloatArray, W: FloatArray) -> FloatArray:
    """``sup {t : N_k - t W >= 0}`` for each matrix ``N_k`` of the stack ``N``.

    ``W`` is positive semidefinite and vanishes outside the rows and columns ``J`` where it
    is nonzero, with ``W_JJ`` positive definite (else NaN: the form does not apply). With
    ``I`` the other indices, the sup is ``-inf`` unless ``N_II > 0``, and then the smallest
    generalised eigenvalue of ``(N_JJ - N_JI N_II^-1 N_IJ, W_JJ)``.
    """
    d = N.shape[-1]
    J = np.flatnonzero(np.any(W.reshape(-1, d, d) != 0, axis=(0, 2)))
    Ic = np.setdiff1d(np.arange(d), J)
    W_JJ = W[..., J[:, None], J[None, :]]
    try:
        Lw = np.linalg.cholesky(0.5 * (W_JJ + np.swapaxes(W_JJ, -1, -2)))
    except np.linalg.LinAlgError:
        return np.full(N.shape[0], np.nan)
    S = N[:, J[:, None], J[None, :]]
    ok = np.ones(N.shape[0], dtype=bool)
    if Ic.size:
        N_II = N[:, Ic[:, None], Ic[None, :]]
        N_IJ = N[:, Ic[:, None], J[None, :]]
        ok = np.linalg.eigvalsh(N_II)[:, 0] > 0
        safe = np.where(ok[:, None, None], N_II, np.eye(Ic.size))
        S = S - np.swapaxes(N_IJ, -1, -2) @ np.linalg.solve(safe, N_IJ)
    # W_JJ = Lw Lw^T: eig(S, W_JJ) = eig(Lw^-1 S Lw^-T)
    X = np.linalg.solve(Lw, np.swapaxes(np.linalg.solve(Lw, S), -1, -2))
    t = np.linalg.eigvalsh(0.5 * (X + np.swapaxes(X, -1, -2)))[:, 0]
    return np.where(ok, t, -np.inf)


def best_value(cond: Condition, As: FloatArray, mu: float, *, larger: bool) -> float:
    """The best ``t`` with ``cond(A, t) >= mu I`` at every Jacobian of ``As`` (affine in t).

    ``larger``: the largest such t (beta, eps); else the smallest (alpha).
    """
    M0 = np.asarray(cond(As, 0.0))
    M1 = np.asarray(cond(As, 1.0)) - M0
    N = M0 - mu * np.eye(M0.shape[-1])
    if larger:
        return float(np.min(sup_scalar(N, -M1)))
    return float(-np.min(sup_scalar(N, M1)))


def _conditions(data: PolytopeData, d: DesignResult) -> dict[str, tuple[Condition, bool]]:
    """Each claimed number as ``(condition of (A, t), larger is better)``, the others fixed."""
    p = data.plant
    B, C, D = p.B, p.C, p.D
    K, L, G = d.K, d.L, d.G
    mats = d.matrices
    Q, R = mats["Q"], mats["R"]

    def beta(A: FloatArray, t: float) -> FloatArray:
        return lower_gain_condition(*detection_system(A, B, C, D, K, L, G), Q, t)

    def perf(A: FloatArray, alpha: float, eps: float) -> FloatArray:
        Ab, Bb, Cb, Db = performance_system(A, B, C, D, K, G, output=d.output)
        if "P" in mats:
            return upper_gain_condition(Ab, Bb, Cb, Db, mats["P"], alpha, eps)
        Ps = mats["P_s"]
        return performance_condition_dual(Ab @ Ps, Bb, Cb @ Ps, Db, Ps, alpha, eps)

    def ctrl(A: FloatArray, t: float) -> FloatArray:
        if "P" in mats:
            return rate_condition(A - B @ K, mats["P"], t)
        return rate_condition(A - B @ K, mats["P_s"], t, dual=True)

    return {
        "beta": (beta, True),
        "alpha": (lambda A, t: perf(A, t, d.eps2), False),
        "eps1": (lambda A, t: rate_condition(A - L @ C, R, t), True),
        "eps2 (Prop. 4)": (lambda A, t: perf(A, d.alpha, t), True),
        "eps2 (ctrl2)": (ctrl, True),
    }


def proven_numbers(data: PolytopeData, design: DesignResult, margin: float) -> dict[str, float]:
    """The best beta, alpha, eps1, eps2 the design's matrices prove on ``data``.

    Each is computed with the other claimed numbers fixed, at acceptance margin
    ``VERIFY_FRACTION * margin``, over the vertices and the sampled exact Jacobians.
    ``eps2`` is the smaller of what Proposition 4 and eq. ctrl2 prove (NaN if either is NaN:
    Python's ``min`` would drop a NaN in the second place and keep the other number).
    """
    As = np.concatenate([np.asarray(data.vertices), np.asarray(data.samples)])
    mu = VERIFY_FRACTION * margin
    out = {k: best_value(c, As, mu, larger=up) for k, (c, up) in _conditions(data, design).items()}
    out["eps2"] = float(np.minimum(out.pop("eps2 (Prop. 4)"), out.pop("eps2 (ctrl2)")))
    return out


def claims_check(data: PolytopeData, design: DesignResult, margin: float) -> Verification:
    """Record of ``claimed <= proven`` (``>=`` for alpha) to ``CLAIM_RTOL``, as slacks.

    ``constant_min_eig`` maps ``"beta (proven ..., claimed ...)"`` etc. to the relative slack
    ``(proven - claimed) / max(|proven|, |claimed|) + CLAIM_RTOL`` (sign flipped for alpha);
    the check passes iff every slack is >= 0 (NaN or -inf never passes).
    """
    proven = proven_numbers(data, design, margin)
    claimed = {"beta": design.beta, "alpha": design.alpha, "eps1": design.eps1}
    claimed["eps2"] = design.eps2
    slack = {
        f"{k} (proven {proven[k]:.7g}, claimed {c:.7g})": claim_slack(c, proven[k], k == "alpha")
        for k, c in claimed.items()
    }
    return Verification.of_slacks("claimed numbers follow from the matrices", slack)


def claim_slack(claimed: float, proven: float, upper: bool) -> float:
    """``(proven - claimed) / max(|proven|, |claimed|) + CLAIM_RTOL`` (sign flipped for an
    ``upper`` number such as alpha, which may be claimed larger than proven, not smaller).

    A claim of exactly 0 that is proven exactly 0 has gap 0 (slack ``CLAIM_RTOL``); a proven
    number that is not finite (nothing proven: -inf, or NaN) keeps its gap unscaled.
    """
    gap = (claimed - proven) if upper else (proven - claimed)
    scale = max(abs(proven), abs(claimed)) if np.isfinite(proven) else 1.0
    rel = gap / scale if scale > 0 else 0.0
    return float(rel + CLAIM_RTOL)
