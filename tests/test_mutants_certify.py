"""Inputs, defaults and records of the certify layer that the mutation run found untested
(docs/mutation.md): refusals that name the argument, documented defaults, to_dict records."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.certify.rates import observer_certificate_for_bound
from wmcasadi.certify.thresholds import TheoreticalThreshold
from wmcasadi.certify.verification import SolveInfo, Verification, min_eig, verify
from wmcasadi.paper.constants import paper_gains


@pytest.fixture(scope="module")
def robot_poly():
    return wm.JacobianPolytope.from_box(wm.plants.single_link_robot(), -np.inf, np.inf)


@pytest.fixture(scope="module")
def scalar_poly():
    plant = wm.plants.linear_plant([[-1.0]], [[1.0]], [[1.0]], [[0.5]])
    return wm.JacobianPolytope.from_box(plant, -np.inf, np.inf)


# ------------------------------------------------------------------ records
def test_solve_info_and_threshold_records_are_their_fields():
    info = SolveInfo("optimal_inaccurate", "CLARABEL", 0.25, 0.5, 7, "slow progress")
    assert info.to_dict() == {
        "status": "optimal_inaccurate",
        "solver": "CLARABEL",
        "compile_time": 0.25,
        "solve_time": 0.5,
        "iterations": 7,
        "message": "slow progress",
    }
    assert not info.optimal and SolveInfo("optimal", "SCS", 0.0, 0.0).optimal
    th = TheoreticalThreshold(threshold=1.5, xtilde_bar=0.75, w_bar=0.1, v_bar=0.05, eps1=0.7)
    assert th.to_dict() == {
        "threshold": 1.5,
        "xtilde_bar": 0.75,
        "w_bar": 0.1,
        "v_bar": 0.05,
        "eps1": 0.7,
    }


def test_verification_record_keys():
    v = Verification(
        margin=0.1,
        vertex_min_eig=np.array([[0.5, 0.2]]),
        sample_min_eig=np.array([0.3]),
        n_samples=4,
        constant_min_eig={"P": 0.05},
        condition_names=("c",),
        passed=False,
    )
    assert v.worst == 0.05
    assert v.to_dict() == {
        "margin": 0.1,
        "passed": False,
        "worst": 0.05,
        "condition_names": ["c"],
        "vertex_min_eig": [[0.5, 0.2]],
        "sample_min_eig": [0.3],
        "n_samples": 4,
        "constant_min_eig": {"P": 0.05},
    }


# --------------------------------------------------- detector_threshold's inputs
def test_detector_threshold_names_each_bad_input(scalar_poly):
    gains = wm.Gains([[1.0]], [[2.0]], [[1.0]])
    with pytest.raises(wm.InvalidInputError, match="gains must be a wmcasadi.Gains; got None$"):
        wm.detector_threshold(scalar_poly, None, (0.1, 0.05))
    with pytest.raises(wm.InvalidInputError, match="gains must be a wmcasadi.Gains; got dict$"):
        wm.detector_threshold(scalar_poly, {"K": 1}, (0.1, 0.05))
    with pytest.raises(wm.InvalidInputError, match=r"^hold_error must be finite and >= 0"):
        wm.detector_threshold(scalar_poly, gains, (0.1, 0.05), hold_error=-1e-3)
    with pytest.raises(wm.InvalidInputError, match="^solver_options must be a mapping"):
        wm.detector_threshold(scalar_poly, gains, (0.1, 0.05), solver_options=[("a", 1)])
    with pytest.raises(wm.InvalidInputError, match=r"^w_bar must be finite and >= 0"):
        wm.detector_threshold(scalar_poly, gains, (-0.1, 0.05))
    with pytest.raises(wm.InvalidInputError, match=r"^v_bar must be finite and >= 0"):
        wm.detector_threshold(scalar_poly, gains, (0.1, -0.05))
    msg = r"^noise must be a noise model with euclidean_bounds \(e\.g\. UniformNoise\) or a pair"
    with pytest.raises(wm.InvalidInputError, match=msg):
        wm.detector_threshold(scalar_poly, gains, "loud")


def test_detector_threshold_accepts_zero_noise_bounds(scalar_poly):
    """v_bar = 0 and hold_error = 0 are allowed (>= 0): the scalar bound is then w / (l c - a),
    by hand, and g_n = (c xtilde_bar)^2."""
    gains = wm.Gains([[1.0]], [[2.0]], [[1.0]])
    th = wm.detector_threshold(scalar_poly, gains, (0.1, 0.0), hold_error=0.0)
    assert th.v_bar == 0.0 and th.xtilde_bar == pytest.approx(0.1 / 3, rel=2e-3)
    assert th.threshold == pytest.approx(th.xtilde_bar**2, rel=1e-12)
    only_v = wm.detector_threshold(scalar_poly, gains, (0.0, 0.05))
    assert only_v.xtilde_bar == pytest.approx(2 * 0.05 / 3, rel=2e-3)
    assert only_v.threshold == pytest.approx((only_v.xtilde_bar + 0.05) ** 2, rel=1e-12)


# ------------------------------------------ observer_certificate_for_bound's defaults
def test_observer_certificate_for_bound_defaults(robot_poly):
    L = paper_gains("paper-opt").L
    cert, xt = observer_certificate_for_bound(robot_poly, L, 0.1, 0.05)
    (check,) = cert.verification.values()
    assert check.n_samples == 1000  # the documented default
    same, xs = observer_certificate_for_bound(robot_poly, L, 0.1, 0.05, n_samples=1000, seed=0)
    (again,) = same.verification.values()
    np.testing.assert_array_equal(check.sample_min_eig, again.sample_min_eig)  # seed 0
    assert xs == xt
    other, _ = observer_certificate_for_bound(robot_poly, L, 0.1, 0.05, seed=1)
    (moved,) = other.verification.values()
    assert not np.array_equal(moved.sample_min_eig, check.sample_min_eig)  # the seed matters
    with pytest.raises(wm.InvalidInputError, match="^solver_options must be a mapping"):
        observer_certificate_for_bound(robot_poly, L, 0.1, 0.05, solver_options=1.0)


def test_contraction_rates_inputs_and_defaults(robot_poly):
    L = paper_gains("paper-opt").L
    with pytest.raises(
        wm.InvalidInputError,
        match=r"^contraction_rates needs K \(for eps2\), L \(for eps1\) or both$",
    ):
        wm.contraction_rates(robot_poly)
    with pytest.raises(wm.InvalidInputError, match="^margin must be"):
        wm.contraction_rates(robot_poly, L=L, margin=-1.0)
    with pytest.raises(wm.InvalidInputError, match="^solver_options must be a mapping"):
        wm.contraction_rates(robot_poly, L=L, solver_options=1.0)
    cert = wm.contraction_rates(robot_poly, L=L)
    (check,) = cert.verification.values()
    assert check.n_samples == 1000  # the documented defaults: 1000 samples, seed 0
    same = wm.contraction_rates(robot_poly, L=L, n_samples=1000, seed=0)
    np.testing.assert_array_equal(
        check.sample_min_eig, next(iter(same.verification.values())).sample_min_eig
    )
    # rtol reaches the bisection: a coarse tolerance stops after fewer solves
    coarse = wm.contraction_rates(robot_poly, L=L, rtol=0.3)
    assert coarse.solves < cert.solves and coarse.eps1 <= cert.eps1 * (1 + 1e-9)


def test_verification_describe_lines():
    failed = Verification(
        margin=1e-7,
        vertex_min_eig=np.array([[2e-7, -3e-4]]),
        sample_min_eig=np.array([5e-7]),
        n_samples=10,
        passed=False,
    )
    assert failed.describe() == (
        "verification FAILED: min eigenvalue -3.000e-04 (required >= 1.0e-07) over 2 vertices "
        "and 10 sampled states"
    )
    # vertices but no sampled state (reverify with n_samples=0): still the eigenvalue line
    no_samples = Verification(
        margin=1e-7,
        vertex_min_eig=np.array([[2e-7, 3e-7]]),
        sample_min_eig=np.full(1, np.inf),
        n_samples=0,
        passed=True,
    )
    assert no_samples.describe() == (
        "verification passed: min eigenvalue 2.000e-07 (required >= 1.0e-07) over 2 vertices "
        "and 0 sampled states"
    )
    constants = Verification(
        margin=0.0,
        vertex_min_eig=np.zeros((0, 0)),
        sample_min_eig=np.zeros(0),
        n_samples=0,
        constant_min_eig={"a": 1.5, "b": -0.25},
        passed=False,
    )
    assert constants.describe() == "check FAILED: a = 1.5, b = -0.25 (required >= 0)"


# ------------------------------------------------------- the independent check's arithmetic
_EPS = np.finfo(np.float64).eps


def test_min_eig_is_lowered_by_its_rounding_bound():
    """min_eig = lambda_min - 10 k eps max|lambda| (k the size): a singular PSD matrix is
    not certified >= 0, and the bound scales with the matrix' own largest eigenvalue."""
    assert min_eig(np.diag([0.0, 1e6])) == pytest.approx(-10 * 2 * _EPS * 1e6, rel=1e-12)
    assert min_eig(np.diag([0.0, 1e6])) < 0
    assert min_eig(np.diag([2.0, 3.0, 4.0])) == pytest.approx(2.0 - 10 * 3 * _EPS * 4.0, rel=1e-15)
    # the symmetric part is what counts: [[0, 2], [0, 0]] has symmetric part [[0, 1], [1, 0]]
    assert min_eig(np.array([[0.0, 2.0], [0.0, 0.0]])) == pytest.approx(-1.0, rel=1e-12)


def test_verify_bounds_the_rounding_of_each_jacobian_separately():
    big, small = np.diag([0.0, 1e6]), np.diag([1.0, 1.0])
    v = verify(lambda As: [As], [big, small], np.zeros((0, 2, 2)), margin=0.5)
    np.testing.assert_allclose(
        v.vertex_min_eig, [[-20 * _EPS * 1e6, 1.0 - 20 * _EPS]], rtol=1e-12, atol=0
    )
    # asymmetric conditions are symmetrised at every Jacobian of a stack
    skew = np.array([[0.0, 2.0], [0.0, 0.0]])
    w = verify(lambda As: [As], [skew, skew], np.zeros((0, 2, 2)), margin=0.1)
    np.testing.assert_allclose(w.vertex_min_eig, [[-1.0, -1.0]], rtol=1e-12)


def test_verify_without_samples_and_at_the_margin():
    def two(As):  # two conditions
        return [As, 2.0 * As]

    vertices = [np.eye(2), 3.0 * np.eye(2), 4.0 * np.eye(2)]
    v = verify(two, vertices, np.zeros((0, 2, 2)), margin=0.5)
    assert v.sample_min_eig.shape == (2,) and np.all(v.sample_min_eig == np.inf)
    assert v.n_samples == 0 and v.vertex_min_eig.shape == (2, 3) and v.passed
    # "at least margin": a smallest eigenvalue equal to the margin passes, for each part
    M = np.diag([1.0, 2.0])
    at = min_eig(M)
    assert verify(lambda As: [As], [M], np.zeros((0, 2, 2)), margin=at).passed
    assert not verify(lambda As: [As], [M], np.zeros((0, 2, 2)), margin=np.nextafter(at, 2)).passed
    assert verify(lambda As: [As], [2 * M], np.array([M]), margin=at).passed
    assert verify(
        lambda As: [As], [2 * M], np.zeros((0, 2, 2)), margin=at, constants={"P": M}
    ).passed


def test_verify_records_the_constants_and_the_condition_names():
    M = np.diag([1.0, 2.0])
    v = verify(
        lambda As: [As, 2.0 * As],
        [M],
        np.array([3.0 * M]),
        margin=0.1,
        constants={"P": 4.0 * M},
        names=("first", "second"),
    )
    assert v.constant_min_eig == {"P": pytest.approx(4.0, rel=1e-12)}
    assert v.condition_names == ("first", "second")
    np.testing.assert_allclose(v.vertex_min_eig, [[1.0], [2.0]], rtol=1e-12)
    np.testing.assert_allclose(v.sample_min_eig, [3.0, 6.0], rtol=1e-12)  # per condition
    assert v.to_dict()["condition_names"] == ["first", "second"]


def test_slack_records_pass_at_zero_and_fail_below():
    """``Verification.of_slacks``: passes iff every slack is >= 0; NaN and -inf fail."""
    assert Verification.of_slacks("c", {"a": 0.0, "b": 2.0}).passed
    assert not Verification.of_slacks("c", {"a": -1e-300, "b": 2.0}).passed
    assert not Verification.of_slacks("c", {"a": np.nan}).passed
    assert not Verification.of_slacks("c", {"a": -np.inf}).passed
    record = Verification.of_slacks("c", {"a": 0.0, "b": 2.0})
    assert record.worst == 0.0 and record.margin == 0.0 and record.n_samples == 0
    assert record.describe() == "check passed: a = 0, b = 2 (required >= 0)"


# ------------------------------------------------------ the conditions, typed again here
def test_condition_defaults_and_a_two_input_dual_form():
    from wmcasadi.certify.conditions import (
        performance_condition_dual,
        performance_system,
        upper_gain_condition,
    )

    rng = np.random.default_rng(4)
    n, m, p = 3, 2, 2
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    C, D = rng.normal(size=(p, n)), rng.normal(size=(p, m))
    P = np.eye(n) + 0.1 * np.ones((n, n))
    # Lemma 1 without eps: -[[A'P + PA + C'C, PB + C'D], [*, D'D - gamma I]]
    lemma1 = -np.block(
        [
            [A.T @ P + P @ A + C.T @ C, P @ B + C.T @ D],
            [(P @ B + C.T @ D).T, D.T @ D - 2.0 * np.eye(m)],
        ]
    )
    np.testing.assert_allclose(upper_gain_condition(A, B, C, D, P, 2.0), lemma1, rtol=1e-14)
    # Proposition 4 in P_s = P^-1 with two inputs: the alpha block is -alpha I, not -alpha / I
    Ps = np.linalg.inv(P)
    dual = -np.block(
        [
            [A @ Ps + Ps @ A.T + 0.3 * Ps, B, Ps @ C.T],
            [B.T, -5.0 * np.eye(m), D.T],
            [C @ Ps, D, -np.eye(p)],
        ]
    )
    got = performance_condition_dual(A @ Ps, B, C @ Ps, D, Ps, 5.0, 0.3)
    np.testing.assert_allclose(got, dual, rtol=1e-13, atol=1e-14)
    # the paper's output is the default reading: (A - BK, BG, C - DK, DG)
    K, G = rng.normal(size=(m, n)), rng.normal(size=(m, m))
    for got_M, want in zip(
        performance_system(A, B, C, D, K, G), (A - B @ K, B @ G, C - D @ K, D @ G), strict=True
    ):
        np.testing.assert_array_equal(got_M, want)
    with pytest.raises(ValueError, match="^output must be 'paper' or 'physical'; got 'other'$"):
        performance_system(A, B, C, D, K, G, output="other")


def test_detector_threshold_takes_a_held_watermark_when_only_its_peak_is_given(scalar_poly):
    # watermark_rate defaults to 0 (xi constant inside a step); a rate widens the bound
    gains = wm.Gains(K=[[0.5]], L=[[0.5]], G=[[1.0]])
    noise = wm.UniformNoise(0.05, 0.05)
    kw = dict(dt=0.01, watermark_peak=1.0, method="peak")
    default = wm.detector_threshold(scalar_poly, gains, noise, **kw).threshold
    held = wm.detector_threshold(scalar_poly, gains, noise, watermark_rate=0.0, **kw).threshold
    moving = wm.detector_threshold(scalar_poly, gains, noise, watermark_rate=1.0, **kw).threshold
    assert default == held
    assert moving > held


# ------------------------------------------------------------------ session-5 sampled run
def test_observer_certificate_records_its_rate_range_and_options(scalar_poly):
    # A - L C = -1 - 0.5 = -1.5: no Lemma 3 rate above -2 * (-1.5) = 3 (docs of the function)
    cert, xt = wm.observer_certificate_for_bound(scalar_poly, [[0.5]], 0.1, 0.05, n_rates=4)
    assert cert.eps1_upper == pytest.approx(3.0, rel=1e-12)
    assert 0 < cert.eps1 < 3.0 and xt > 0
    assert cert.options == {"margin": 1e-6, "n_rates": 4, "w_bar": 0.1, "v_bar": 0.05}
    with pytest.raises(wm.CertificateError, match=r"A_x - L C is not Hurwitz .*bound -2"):
        wm.observer_certificate_for_bound(scalar_poly, [[-2.0]], 0.1, 0.05)


def test_observer_error_bound_refusals_name_the_argument():
    L, R = [[0.5]], [[2.0]]
    with pytest.raises(wm.InvalidInputError, match="w_bar must be finite and >= 0"):
        wm.observer_error_bound(L, R, 1.0, -0.1, 0.05)
    with pytest.raises(wm.InvalidInputError, match="R must be symmetric"):  # 40 % apart
        wm.observer_error_bound([[0.5], [0.1]], [[1.0, 0.5], [0.3, 1.0]], 1.0, 0.1, 0.05)


def test_threshold_messages_and_the_solver_reaching_theorem1(scalar_poly):
    gains = wm.Gains(K=[[0.5]], L=[[0.5]], G=[[1.0]])
    noise = wm.UniformNoise(0.05, 0.05)
    needs_dt = (
        r"^method='peak' bounds the sampled loop and needs dt \(its sample period\); give dt, "
        r"or method='theorem1' for the paper's continuous-time bound$"
    )
    with pytest.raises(wm.InvalidInputError, match=needs_dt):
        wm.detector_threshold(scalar_poly, gains, noise, method="peak")
    with pytest.raises(wm.InvalidInputError, match="'NOSUCH' is not an installed"):  # reaches Thm 1
        wm.detector_threshold(scalar_poly, gains, noise, method="theorem1", solver="NOSUCH")
    with pytest.raises(wm.InvalidInputError, match=r"^C must be finite"):
        wm.theoretical_threshold([[np.nan]], [[0.5]], [[2.0]], 1.0, 0.1, 0.05)


def test_a_loop_that_is_not_hurwitz_records_its_negative_rate_bound(scalar_poly):
    # A - B K = -1 + 2 = 1: no controller rate; the record keeps the bound -2 * 1 = -2
    c = wm.contraction_rates(scalar_poly, K=[[-2.0]], L=[[0.5]])
    assert not c.success and np.isnan(c.eps2) and c.eps2_upper == -2.0
    assert c.eps1_upper == pytest.approx(3.0, rel=1e-12) and c.eps1 > 2.9
    assert "controller: the closed loop is not Hurwitz at vertex 0 (max Re eig 1)" in c.message
    assert c.options == {"margin": 1e-6, "rtol": 1e-3, "solver": "CLARABEL", "seed": 0,
                         "n_samples": 1000}  # fmt: skip
    # a bisection of optimal and infeasible solves only says its rate, no solver trouble
    assert c.message.startswith(f"observer: certified rate {c.eps1:.6g}; controller:")


def test_a_merged_term_keeps_its_scale_when_a_later_member_represents_it():
    # x0 x1^2 and 4 x0 x1^2 on x0 in [0, 1]: the square encloses tighter, so the second
    # atom represents the group (ratio 4) and the entry 5 x0 x1^2 spans exactly [0, 5]
    x = ca.SX.sym("x", 3)
    loose, tight = (x[0] * x[1]) * x[1], x[0] * (2 * x[1]) ** 2
    f = ca.vertcat(x[2] * (loose + tight) - x[0], -x[1], -x[2])
    plant = wm.Plant(x, f, [[0], [0], [1]], [[1, 0, 0]], [[0]])
    poly = wm.JacobianPolytope.from_box(plant, [0, -1, -1], [1, 1, 1])
    entry = np.array(poly.vertices)[:, 0, 2]
    assert entry.min() == 0.0 and entry.max() == pytest.approx(5.0, rel=1e-12)


def test_enclose_refuses_an_x_that_is_not_a_symbolic_column():
    from wmcasadi.model._intervals import enclose

    y = ca.SX.sym("y", 2)
    for bad in (2 * y, y.T):  # an expression of symbols; a row of symbols
        with pytest.raises(wm.InvalidInputError, match="x must be a column of purely symbolic"):
            enclose(y[0] * y[1], bad, [-1, -1], [1, 1])


@pytest.mark.parametrize("power, scale", [(3.5, 1.0), (3.0, 4.0)])
def test_a_power_and_a_division_by_a_constant_keep_their_range(power, scale):
    # J[0, 1] = x0^p / scale on x0 in [0, 2]: the polytope spans exactly [0, 2^p / scale]
    x = ca.SX.sym("x", 2)
    term = x[0] ** power if scale == 1.0 else x[0] ** power / scale
    plant = wm.Plant(x, ca.vertcat(x[1] * term - x[0], -x[1]), [[0], [1]], [[1, 0]], [[0]])
    poly = wm.JacobianPolytope.from_box(plant, [0, -1], [2, 1])
    entry = np.array(poly.vertices)[:, 0, 1]
    assert entry.min() == pytest.approx(0.0, abs=1e-12)
    assert entry.max() == pytest.approx(2.0**power / scale, rel=1e-12)
