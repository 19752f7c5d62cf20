"""Issue 11, item 4 (LMI scale): the vertex conditions as one batched PSD constraint give the
results of the per-vertex formulation, and the long LMI runs show a progress bar.

The oracle is the formulation before the batching: every condition built one vertex at a time
(``VertexBasis.pays`` forced off), and for the thresholds also every LMI compiled anew on a
fresh ``cp.Problem`` (no parameter reuse).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

import cvxpy as cp
import numpy as np
import pytest

import wmcasadi as wm
import wmcasadi.certify.lmi as lmi
from wmcasadi.certify._vertex_lmi import VertexBasis, vertex_psd
from wmcasadi.certify.conditions import rate_condition
from wmcasadi.exceptions import InvalidInputError

NOISE = wm.UniformNoise(0.05, 0.05)
# the designs here sit at the feedthrough cap (the robot's default case); not the subject
pytestmark = pytest.mark.filterwarnings("ignore::wmcasadi.exceptions.DegenerateDesignWarning")


@pytest.fixture(scope="module")
def chain() -> wm.JacobianPolytope:
    inf = np.full(3, np.inf)
    return wm.JacobianPolytope.from_box(wm.plants.tank_chain(3), -inf, inf)


@pytest.fixture(scope="module")
def robot_poly() -> wm.JacobianPolytope:
    inf = np.full(4, np.inf)
    return wm.JacobianPolytope.from_box(wm.plants.single_link_robot(), -inf, inf)


@contextlib.contextmanager
def batched(on: bool) -> Iterator[None]:
    """Force the batched form (wherever the basis is exact) or the per-vertex form."""
    real = VertexBasis.pays
    VertexBasis.pays = property(lambda self: self.exact and on)  # type: ignore[method-assign,assignment]
    try:
        yield
    finally:
        VertexBasis.pays = real  # type: ignore[method-assign]


@contextlib.contextmanager
def fresh_problems() -> Iterator[None]:
    """Every LMI solve on a new cp.Problem of the same objective and constraints."""
    real = lmi.solve
    mods = [
        m
        for name, m in list(sys.modules.items())
        if name.startswith("wmcasadi") and getattr(m, "solve", None) is real
    ]

    def fresh(problem: cp.Problem, **kw: object) -> object:
        return real(cp.Problem(problem.objective, problem.constraints), **kw)  # type: ignore[arg-type]

    for m in mods:
        m.solve = fresh  # type: ignore[attr-defined]
    try:
        yield
    finally:
        for m in mods:
            m.solve = real  # type: ignore[attr-defined]


def rel(a: object, b: object) -> float:
    a_, b_ = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a_ - b_).max() / max(np.abs(b_).max(), 1e-12))


# ------------------------------------------------------------------ the batched constraint


def test_vertex_basis_reconstructs_the_vertices(chain):
    vb = VertexBasis(chain.vertices)
    assert vb.rank == 3 and vb.exact  # three tanh terms: three directions
    V = np.array(chain.vertices)
    np.testing.assert_allclose(vb.lam.sum(axis=1), 1.0, rtol=0, atol=1e-14)
    recon = np.einsum("vj,jab->vab", vb.lam, V[list(vb.anchors)])
    np.testing.assert_allclose(recon, V, rtol=0, atol=1e-14)
    assert not VertexBasis(V[:1]).pays  # one vertex: nothing to batch


def test_batched_stack_equals_the_condition_at_each_vertex(chain):
    """The (V, n, n) expression, evaluated at a random certificate, is the numpy condition
    of conditions.py at every vertex (written independently of the decomposition)."""
    V = np.array(chain.vertices)
    X = cp.Variable((3, 3), symmetric=True)
    eps = cp.Parameter(nonneg=True, value=0.7)
    with batched(True):
        (con,) = vertex_psd(lambda A: rate_condition(A, X, eps), V, 1e-3 * np.eye(3))
    assert con.args[0].shape == (8, 3, 3)
    rng = np.random.default_rng(3)
    M = rng.standard_normal((3, 3))
    X.value = M + M.T
    want = [-(A.T @ X.value + X.value @ A + 0.7 * X.value) - 1e-3 * np.eye(3) for A in V]
    np.testing.assert_allclose(con.args[0].value, np.array(want), rtol=1e-12, atol=1e-12)


# --------------------------------------------------------- results against the old formulation


def _design(poly, on):
    with batched(on):
        return wm.codesign(poly, alpha=4.0, iterations=3, progress=False)


@pytest.mark.parametrize("name", ["robot_poly", "chain"])
def test_codesign_unchanged_by_the_batching(name, request):
    poly = request.getfixturevalue(name)
    new, old = _design(poly, True), _design(poly, False)
    assert new.success and old.success
    assert new.alpha == old.alpha
    assert rel(new.beta, old.beta) < 1e-5
    assert rel(new.gains.G, old.gains.G) < 1e-5
    # beta sits at the feedthrough cap alpha here, where K (and with it L) is not unique
    # (docs/codesign.md): the certificates are what must hold, and each design's own
    # independent checks passed
    assert all(v.passed for v in new.verification.values())


@pytest.mark.parametrize("name", ["robot_poly", "chain"])
def test_thresholds_unchanged_against_fresh_per_vertex_problems(name, request):
    poly = request.getfixturevalue(name)
    gains = _design(poly, False).gains
    with batched(True):
        new = wm.detector_threshold(poly, gains, NOISE, progress=False)
        rates = wm.contraction_rates(poly, L=gains.L, K=gains.K)
    with batched(False), fresh_problems():
        old = wm.detector_threshold(poly, gains, NOISE, progress=False)
        rates_old = wm.contraction_rates(poly, L=gains.L, K=gains.K)
    assert rel(new.threshold, old.threshold) < 1e-6
    assert rel(new.eps1, old.eps1) < 1e-9  # the same bisection decisions
    assert rel(rates.eps1, rates_old.eps1) < 1e-9
    assert rel(rates.eps2, rates_old.eps2) < 1e-9
    assert rates.success and rates_old.success


# ------------------------------------------------------------------------------ progress


def test_threshold_progress_bar_shown_on_request_only(chain, capsys):
    gains = _design(chain, True).gains
    wm.detector_threshold(chain, gains, NOISE, progress=True)
    assert "Theorem 1 (8 vertices)" in capsys.readouterr().err
    # None (the default): only on a terminal, and pytest's stderr is none
    wm.detector_threshold(chain, gains, NOISE)
    wm.detector_threshold(chain, gains, NOISE, progress=False)
    assert "Theorem 1" not in capsys.readouterr().err


def test_codesign_progress_bar_shown_on_request_only(robot_poly, capsys):
    wm.codesign(robot_poly, alpha=4.0, iterations=1, progress=True)
    err = capsys.readouterr().err
    assert "codesign, 2 vertices" in err
    wm.codesign(robot_poly, alpha=4.0, iterations=1)
    assert "codesign" not in capsys.readouterr().err


def test_progress_must_be_bool_or_none(robot_poly):
    gains = wm.Gains(np.zeros((1, 4)), np.zeros((4, 1)), np.eye(1))
    with pytest.raises(InvalidInputError, match="progress must be True, False or None"):
        wm.detector_threshold(robot_poly, gains, NOISE, progress="yes")
    with pytest.raises(InvalidInputError, match="got 1"):
        wm.codesign(robot_poly, alpha=4.0, progress=1)
