"""Common quadratic storage LMIs of the preflight, each solved by Clarabel and re-checked.

Three feasibility problems on the vertices ``A_v`` of a Jacobian polytope (``docs/preflight.md``,
Sec. 2), all in the normalised form ``X >= I`` (each is homogeneous in its variables):

* ``"zero"``: ``X`` with ``-(He(X A_z,v)) >= margin I``, ``A_z,v = A_v - B D^-1 C`` (the
  zero dynamics have a common Lyapunov function);
* ``"controller"``: ``S, Y`` with ``-(He(A_v S - B Y)) >= margin I`` (one ``K = Y S^-1``
  stabilises every vertex with a common Lyapunov function ``S^-1``: quadratic stabilisability);
* ``"observer"``: ``R, W`` with ``-(He(R A_v - W C)) >= margin I`` (one ``L = R^-1 W``:
  quadratic detectability).

A solution is accepted only after :func:`~wmcasadi.certify.verification.verify` finds
eq. ctrl2 / obsv2 at rate 0 (``rate_condition``) with ``lambda_min >= margin / 10`` at every
vertex and at the exact Jacobian of every sampled state.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from ._polydata import CERTIFICATE_NORM_BOUND
from ._vertex_lmi import vertex_psd
from .conditions import rate_condition
from .lmi import MARGIN_TRIES, is_infeasible, solve
from .verification import VERIFY_FRACTION, SolveInfo, Verification, verify

__all__ = ["StorageResult", "common_storage"]


@dataclass(frozen=True, slots=True)
class StorageResult:
    """Outcome of one storage LMI.

    Attributes
    ----------
    exists : bool
        True only if the solve was optimal and the independent check passed.
    infeasible : bool
        True if the solver proved the LMI infeasible (then no such storage exists).
    X : ndarray or None
        The storage matrix (``X``, ``S`` or ``R``).
    gain : ndarray or None
        ``K = Y S^-1`` or ``L = R^-1 W`` (None for ``"zero"``).
    solve : SolveInfo
        The last solver record.
    verification : Verification or None
        The independent check of the accepted (or last) solution.
    """

    exists: bool
    infeasible: bool
    X: FloatArray | None
    gain: FloatArray | None
    solve: SolveInfo
    verification: Verification | None


def common_storage(
    kind: str,
    vertices: FloatArray,
    samples: FloatArray,
    M: FloatArray | None,
    *,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> StorageResult:
    """Solve and check one storage LMI; ``M`` is ``B`` (controller), ``C`` (observer) or None.

    For ``"zero"``, ``vertices`` and ``samples`` are already the zero-dynamics Jacobians.
    """
    n = vertices.shape[1]
    X = cp.Variable((n, n), symmetric=True)
    G: Any = None  # Y (m x n) of the controller, W (n x p) of the observer
    if M is not None:
        G = cp.Variable((M.shape[1], n) if kind == "controller" else (n, M.shape[0]))
    last: StorageResult | None = None
    for factor in MARGIN_TRIES:
        mu = margin * factor
        lmis = vertex_psd(lambda A: _lmi(kind, A, X, G, M), vertices, mu * np.eye(n))
        cons = [X >> np.eye(n), *lmis]
        info = solve(cp.Problem(cp.Minimize(0), cons), solver=solver, solver_options=solver_options)
        if info.status == cp.OPTIMAL_INACCURATE:  # an unbounded optimum: restrict ||X||
            bounded = [*cons, X << CERTIFICATE_NORM_BOUND * np.eye(n)]
            info = solve(
                cp.Problem(cp.Minimize(0), bounded), solver=solver, solver_options=solver_options
            )
        if not info.optimal or X.value is None:
            return StorageResult(False, is_infeasible(info), None, None, info, None)
        Xv = np.asarray(X.value)
        gain = None if G is None else _gain(kind, Xv, np.asarray(G.value))
        check = verify(
            functools.partial(_closed, kind, Xv=Xv, gain=gain, M=M),
            vertices,
            samples,
            margin=VERIFY_FRACTION * mu,
            constants={"X": Xv},
            names=(f"{kind} storage",),
        )
        last = StorageResult(check.passed, False, Xv, gain, info, check)
        if check.passed:
            break
    assert last is not None
    return last


def _lmi(kind: str, A: FloatArray, X: Any, G: Any, M: Any) -> Any:
    if kind == "zero":
        lyap = A.T @ X + X @ A
    elif kind == "controller":  # He(A S - B Y)
        lyap = A @ X + X @ A.T - M @ G - G.T @ M.T
    else:  # He(R A - W C)
        lyap = X @ A + A.T @ X - G @ M - M.T @ G.T
    return -0.5 * (lyap + lyap.T)


def _gain(kind: str, Xv: FloatArray, Gv: FloatArray) -> FloatArray:
    # K = Y S^-1 (Y is m x n), L = R^-1 W (W is n x p)
    out = np.linalg.solve(Xv.T, Gv.T).T if kind == "controller" else np.linalg.solve(Xv, Gv)
    return np.asarray(out, dtype=np.float64)


def _closed(kind: str, A: FloatArray, *, Xv: FloatArray, gain: Any, M: Any) -> list[Any]:
    """The checked condition: eq. ctrl2 / obsv2 at rate 0 with the recovered gain."""
    if kind == "zero":
        return [rate_condition(A, Xv, 0.0)]
    if kind == "controller":
        return [rate_condition(A - M @ gain, Xv, 0.0, dual=True)]
    return [rate_condition(A - gain @ M, Xv, 0.0)]
