"""Seeded sampling of a (possibly unbounded) state box and inner ranges of a scalar function.

These give *inner* estimates (values actually attained in the box) for the tightness report
of the Jacobian polytope; the rigorous *outer* bounds come from :mod:`wmcasadi.intervals`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .._validation import FloatArray

__all__ = [
    "WIDE_RANGE",
    "NARROW_RANGE",
    "sample_box",
    "sampled_values",
    "sampled_range",
    "refine_range",
]

#: Where a bound is infinite, a coordinate is drawn on a wide or a narrow finite range
#: (probability 1/2 each): far states for the tails, near ones for detail around 0.
WIDE_RANGE, NARROW_RANGE = 1e3, 10.0
_REFINE_STARTS = 3  # local optimisations per direction, from the best samples


def sample_box(
    lower: FloatArray, upper: FloatArray, n_samples: int, rng: np.random.Generator | int | None
) -> FloatArray:
    """States in ``[lower, upper]``, shape ``(n_samples, n)``.

    Uniform where both bounds are finite. Otherwise uniform on ``[-r, r]`` (both infinite),
    ``[lo, lo + 2r]`` or ``[hi - 2r, hi]`` (one infinite), with ``r`` drawn per entry from
    ``WIDE_RANGE`` and ``NARROW_RANGE``.
    """
    gen = np.random.default_rng(rng)
    finite = np.isfinite(lower) & np.isfinite(upper)
    X = gen.uniform(
        np.where(finite, lower, 0.0), np.where(finite, upper, 0.0), size=(n_samples, lower.size)
    )
    for i in np.flatnonzero(~finite):
        r = np.where(gen.random(n_samples) < 0.5, WIDE_RANGE, NARROW_RANGE)
        if np.isfinite(lower[i]):
            a, b = lower[i], lower[i] + 2 * r
        elif np.isfinite(upper[i]):
            a, b = upper[i] - 2 * r, upper[i]
        else:
            a, b = -r, r
        X[:, i] = a + (b - a) * gen.random(n_samples)
    return X


def sampled_values(fun: ca.Function, X: FloatArray) -> FloatArray:
    """``fun`` at every row of ``X`` (one mapped CasADi call); NaN where not finite."""
    v = np.asarray(fun.map(X.shape[0])(X.T), dtype=np.float64).reshape(-1)
    return np.where(np.isfinite(v), v, np.nan)


def sampled_range(fun: ca.Function, X: FloatArray) -> tuple[float, float]:
    """Smallest and largest finite value of ``fun`` on the rows of ``X`` (NaN if none)."""
    v = sampled_values(fun, X)
    if np.isnan(v).all():
        return np.nan, np.nan
    return float(np.nanmin(v)), float(np.nanmax(v))


def refine_range(
    fun: ca.Function, X: FloatArray, lower: FloatArray, upper: FloatArray
) -> tuple[float, float]:
    """Range of ``fun`` found by L-BFGS-B in the box, started from the best rows of ``X``.

    Returns the sampled range widened by whatever the local searches reach; every value is
    attained at a state of the box, so the result is still an inner estimate.
    """
    from scipy.optimize import minimize  # imported on use: 0.3 s a simulation does not need

    v = sampled_values(fun, X)
    if np.isnan(v).all():
        return np.nan, np.nan
    x = ca.SX.sym("x", X.shape[1])
    theta = fun(x)
    value_grad = ca.Function("theta_grad", [x], [theta, ca.gradient(theta, x)])
    bounds = [
        (a if np.isfinite(a) else None, b if np.isfinite(b) else None)
        for a, b in zip(lower, upper, strict=True)
    ]
    found = [float(np.nanmin(v)), float(np.nanmax(v))]
    for side, sign in enumerate((1.0, -1.0)):  # minimise theta, then -theta

        def objective(z: FloatArray, sign: float = sign) -> tuple[float, FloatArray]:
            val, grad = value_grad(z)
            return sign * float(val), sign * np.asarray(grad, dtype=np.float64).reshape(-1)

        starts = np.argsort(sign * np.nan_to_num(v, nan=sign * np.inf))[:_REFINE_STARTS]
        for start in starts:
            res = minimize(objective, X[start], jac=True, method="L-BFGS-B", bounds=bounds)
            value = float(fun(np.clip(res.x, lower, upper)))  # re-evaluated inside the box
            if np.isfinite(value):
                found[side] = min(found[side], value) if side == 0 else max(found[side], value)
    return found[0], found[1]
