"""Test plants shared by several test files.

:func:`van_der_pol`: a finite-box test plant for the reachable-set, invariance and guarantee
tests.

Van der Pol oscillator (van der Pol 1926; Khalil, *Nonlinear Systems*, 3rd ed., Sec. 1.2.4)
forced through the velocity equation, ``x1' = x2``, ``x2' = mu (1 - x1^2) x2 - x1 + u``,
with the measured output ``y = 2 x1 + 3 x2 + u`` (feedthrough D = 1; the output weights
make the zero dynamics ``A_x - B D^-1 C`` Hurwitz on the box, which Proposition 3 needs).
On the box ``|x1| <= 1.2``, ``|x2| <= 2`` the Jacobian has two scheduling parameters,
``x1 x2`` and ``x1^2``. K and L are computed here by the standard LMIs of Lemma 3
(eq. ctrl2 in ``(S, Y = K S)``, eq. obsv2 in ``(R, W = R L)``, ERRATA 6) with the smallest
gain norm at fixed rates; they are not tuned to the tests.
"""

from __future__ import annotations

import casadi as ca
import cvxpy as cp
import numpy as np

import wmcasadi as wm

MU = 0.3
BOX = (np.array([-1.2, -2.0]), np.array([1.2, 2.0]))


def van_der_pol() -> tuple[wm.Plant, wm.JacobianPolytope]:
    """The plant and its polytope on :data:`BOX`."""
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(x[1], MU * (1 - x[0] ** 2) * x[1] - x[0])
    plant = wm.Plant(x, f, B=[[0.0], [1.0]], C=[[2.0, 3.0]], D=[[1.0]], name="van_der_pol")
    return plant, wm.JacobianPolytope.from_box(plant, *BOX)


def lemma3_gains(poly: wm.JacobianPolytope, eps_K: float = 2.0, eps_L: float = 1.0) -> wm.Gains:
    """K, L from eq. ctrl2 / eq. obsv2 at rates eps_K, eps_L, with G = 1."""
    V = np.array(poly.vertices)
    B, C = poly.plant.B, poly.plant.C
    n = V.shape[1]
    S, Y, t = cp.Variable((n, n), symmetric=True), cp.Variable((1, n)), cp.Variable()
    cons = [S >> np.eye(n)] + [-(A @ S + S @ A.T - B @ Y - Y.T @ B.T + eps_K * S) >> 0 for A in V]
    cons.append(cp.bmat([[t * np.eye(1), Y], [Y.T, S]]) >> 0)
    cp.Problem(cp.Minimize(t), cons).solve(solver="CLARABEL")
    K = Y.value @ np.linalg.inv(S.value)
    R, W, t = cp.Variable((n, n), symmetric=True), cp.Variable((n, 1)), cp.Variable()
    cons = [R >> np.eye(n)]
    cons += [-(A.T @ R + R @ A - C.T @ W.T - W @ C + eps_L * R) >> 0 for A in V]
    cons.append(cp.bmat([[t * np.eye(1), W.T], [W, R]]) >> 0)
    cp.Problem(cp.Minimize(t), cons).solve(solver="CLARABEL")
    L = np.linalg.solve(R.value, W.value)
    return wm.Gains(K, L, np.array([[1.0]]), name="vdp-lemma3")
