"""Issue 11, item 4 (LMI scale): vertex conditions over many vertices are solved by
constraint generation (wmcasadi/certify/_working_set.py, docs/lmi_scale.md).

The oracle is the same problem solved on all vertices at once (constraint generation off:
``MIN_VERTICES`` above the vertex count), and the certificates are re-checked here with
numpy at every vertex, written independently of the library's check.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import cvxpy as cp
import numpy as np
import pytest

import wmcasadi as wm
import wmcasadi.certify._working_set as ws
import wmcasadi.certify.lmi as lmi
from wmcasadi.certify._vertex_lmi import vertex_psd
from wmcasadi.certify.conditions import rate_condition

NOISE = wm.UniformNoise(0.05, 0.05)


@pytest.fixture(scope="module")
def chain64() -> wm.JacobianPolytope:
    inf = np.full(6, np.inf)
    return wm.JacobianPolytope.from_box(wm.plants.tank_chain(6), -inf, inf)


# an observer gain with a Hurwitz A - L C at every vertex of the chain (near the one
# codesign gives it)
L6 = np.array([[0.96], [-0.05], [-0.034], [-0.011], [0.045], [0.13]])


@contextlib.contextmanager
def all_vertices() -> Iterator[None]:
    """Constraint generation off: every vertex condition solved on all vertices at once."""
    real = ws.MIN_VERTICES
    ws.MIN_VERTICES = 10**9
    try:
        yield
    finally:
        ws.MIN_VERTICES = real


@contextlib.contextmanager
def cone_counts() -> Iterator[list[int]]:
    """The number of PSD cones of every problem handed to the solver."""
    real, counts = lmi._solve_retrying, []

    def counted(problem: cp.Problem, *a: object) -> object:
        n = 0
        for con in problem.constraints:
            if isinstance(con, cp.constraints.PSD):
                shape = con.args[0].shape
                n += shape[0] if len(shape) == 3 else 1
        counts.append(n)
        return real(problem, *a)  # type: ignore[arg-type]

    lmi._solve_retrying = counted  # type: ignore[assignment]
    try:
        yield counts
    finally:
        lmi._solve_retrying = real


def rate_min_eigs(V: np.ndarray, R: np.ndarray, eps: float) -> np.ndarray:
    """lambda_min(-(A' R + R A + eps R)) at every vertex, written here."""
    M = -(np.swapaxes(V, 1, 2) @ R + R @ V + eps * R)
    return np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, 1, 2)))[:, 0]


def test_rates_and_threshold_equal_the_all_vertex_solves(chain64):
    gains = wm.Gains(np.zeros((1, 6)), L6, np.eye(1))
    with cone_counts() as counts:
        rates = wm.contraction_rates(chain64, L=L6)
        th = wm.detector_threshold(chain64, gains, NOISE, progress=False)
    with all_vertices():
        rates_all = wm.contraction_rates(chain64, L=L6)
        th_all = wm.detector_threshold(chain64, gains, NOISE, progress=False)
    assert rates.success and rates_all.success
    # feasibility at a rate is a property of the problem, so the bisections agree to their
    # resolution (rtol 1e-3): a verified certificate at the last steps, next to the largest
    # rate, depends on the solver's numbers (R is ill-conditioned there)
    assert rates.eps1 == pytest.approx(rates_all.eps1, rel=2e-3)
    assert th.threshold == pytest.approx(th_all.threshold, rel=1e-2)
    # the solver saw a working set, never all 64 vertex cones plus R >= I
    assert max(counts) < 64
    V = np.array(chain64.vertices) - L6 @ chain64.plant.C
    assert rate_min_eigs(V, rates.R, rates.eps1).min() >= 1e-7


def test_upper_gain_equals_the_all_vertex_optimum(chain64):
    """Lemma 1, min gamma: a unique optimal value, the same with and without the working set."""
    kw = dict(K=np.zeros((1, 6)), G=np.eye(1))
    cert = wm.performance_gain(chain64, **kw)
    with all_vertices():
        full = wm.performance_gain(chain64, **kw)
    assert cert.success and full.success
    assert cert.value == pytest.approx(full.value, rel=1e-5)
    P, g = cert.matrices["P"], cert.value
    A = np.array(chain64.vertices)
    B, C, D = chain64.plant.B, chain64.plant.C, chain64.plant.D
    for Av in A:  # Lemma 1 at every vertex, written out here
        M11 = Av.T @ P + P @ Av + 1e-3 * P + C.T @ C  # with Proposition 4's eps P
        M12 = P @ B + C.T @ D
        M = -np.block([[M11, M12], [M12.T, D.T @ D - g * np.eye(1)]])
        assert np.linalg.eigvalsh(0.5 * (M + M.T))[0] > 0


def test_infeasible_restriction_reads_infeasible(chain64):
    """Above the necessary bound -2 max Re eig no rate certificate exists: the working set's
    relaxation is already infeasible, and that is reported (never as a solution)."""
    V = np.array(chain64.vertices) - L6 @ chain64.plant.C
    bound = -2 * max(np.linalg.eigvals(A).real.max() for A in V)
    X = cp.Variable((6, 6), symmetric=True)
    cons = vertex_psd(lambda A: rate_condition(A, X, 1.01 * bound), V, 1e-6 * np.eye(6))
    assert ws.vertex_condition(cons[0]) is not None  # generated, not all at once
    info = lmi.solve(cp.Problem(cp.Minimize(0), [*cons, X >> np.eye(6)]))
    assert info.status.startswith("infeasible")


def test_violated_ranks_the_vertices_outside_the_working_set():
    """A hand-made condition: M_v = diag(v - 5, 1) over 40 vertices, working set {7, 8}:
    lambda_min is 1 there, so the vertices with lambda_min < 0 (v < 5) are the violated
    ones, worst first."""
    x = cp.Variable()
    x.value = 0.0
    vals = np.arange(40.0) - 5.0
    full = cp.multiply(np.stack([np.diag([v, 1.0]) for v in vals]), 1.0) + x
    cond = ws.VertexCondition(full, lambda W: [], (7, 8))
    cond.working = [7, 8]
    assert cond.violated() == [0, 1, 2, 3, 4]
    cond.working = [0]  # the worst on the working set is -5 < 0: nothing is worse
    assert cond.violated() == []


def test_problem_reads_status_and_value_of_its_last_restriction(chain64):
    """After a solve by constraint generation, problem.status and problem.value read as
    after a solve on all vertices (the ellipsoid certificate reads problem.value)."""
    V = np.array(chain64.vertices) - L6 @ chain64.plant.C
    X = cp.Variable((6, 6), symmetric=True)
    cons = vertex_psd(lambda A: rate_condition(A, X, 0.5), V, 1e-6 * np.eye(6))
    problem = cp.Problem(cp.Minimize(cp.trace(X)), [*cons, X >> np.eye(6)])
    with cone_counts() as counts:
        info = lmi.solve(problem)
    assert info.optimal and problem.status == "optimal" and max(counts) < 64
    assert problem.value == pytest.approx(np.trace(X.value), rel=1e-7)
    with all_vertices():
        Y = cp.Variable((6, 6), symmetric=True)
        full = vertex_psd(lambda A: rate_condition(A, Y, 0.5), V, 1e-6 * np.eye(6))
        reference = cp.Problem(cp.Minimize(cp.trace(Y)), [*full, Y >> np.eye(6)])
        lmi.solve(reference)
    assert problem.value == pytest.approx(reference.value, rel=1e-6)
    assert rate_min_eigs(V, X.value, 0.5).min() >= 1e-7
