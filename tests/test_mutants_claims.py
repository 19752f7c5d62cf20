"""Re-verification of a design's claimed numbers (design/_claims.py) against oracles written
here: a bisection on eigenvalues of the paper's matrices, typed again, for the best beta,
alpha, eps1, eps2 a design's matrices prove (both forms of Proposition 4, both output
readings), brute force for the generalised eigenvalue ``sup_scalar``, and the margin rules
of ``reverify_margin``. Written for the survivors of the mutation run (docs/mutation.md)."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.certify._polydata import PolytopeData
from wmcasadi.certify.verification import DEFAULT_MARGIN, VERIFY_FRACTION
from wmcasadi.design._claims import (
    CLAIM_RTOL,
    claim_slack,
    claims_check,
    proven_numbers,
    reverify_margin,
    sup_scalar,
)

INF4 = np.full(4, np.inf)


@pytest.fixture(scope="module")
def robot_poly():
    return wm.JacobianPolytope.from_box(wm.plants.single_link_robot(), -INF4, INF4)


@pytest.fixture(scope="module")
def data(robot_poly):
    return PolytopeData(robot_poly, 200, 0)


@pytest.fixture(scope="module")
def designs(robot_poly):
    """P-form (Algorithm 2) and P_s-form (initial design) designs, both output readings."""
    return {
        "codesign paper": wm.codesign(robot_poly, alpha=4.0, iterations=3, progress=False),
        "codesign physical": wm.codesign(
            robot_poly, alpha=4.0, iterations=3, output="physical", progress=False
        ),
        "initial paper": wm.initial_design(robot_poly, alpha=4.0),
        "initial physical": wm.initial_design(robot_poly, alpha=4.0, output="physical"),
    }


# ------------------------------------------------------------------ the oracle
def _lam_min(Ms: np.ndarray) -> float:
    return float(np.linalg.eigvalsh(0.5 * (Ms + np.swapaxes(Ms, -1, -2)))[:, 0].min())


def _bisect(holds, larger: bool, lo: float = -1e3, hi: float = 1e3) -> float:
    """Best t with holds(t) on [lo, hi]; holds is monotone (true below/above the best)."""
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if holds(mid) == larger:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * max(1.0, abs(mid)):
            break
    return 0.5 * (lo + hi)


def _oracle(data, d, mu):
    """The best numbers, each with the others as claimed, from the paper's matrices."""
    B, C, D = data.plant.B, data.plant.C, data.plant.D
    K, L, G = d.K, d.L, d.G
    As = np.concatenate([data.vertices, data.samples])
    n, m = B.shape
    Q, R = d.matrices["Q"], d.matrices["R"]
    Co, Do = (C - D @ K, D @ G) if d.output == "paper" else (C, np.zeros((C.shape[0], m)))
    Ac = As - B @ K

    def prop3(beta):  # Proposition 3 >= mu I
        Ab = As - B @ K - L @ (C - D @ K)
        Bb, Cb, Db = (B - L @ D) @ G, C - D @ K, D @ G
        top = np.concatenate(
            [
                np.swapaxes(Ab, 1, 2) @ Q + Q @ Ab + Cb.T @ Cb,
                np.broadcast_to(Q @ Bb + Cb.T @ Db, (len(As), n, m)),
            ],
            axis=2,
        )
        bottom = np.concatenate([np.broadcast_to((Q @ Bb + Cb.T @ Db).T, (len(As), m, n)),
                                 np.broadcast_to(Db.T @ Db - beta * np.eye(m), (len(As), m, m))],
                                axis=2)  # fmt: skip
        return _lam_min(np.concatenate([top, bottom], axis=1)) >= mu

    def prop4(alpha, eps):  # -(Proposition 4) >= mu I, in the design's form
        N = len(As)
        if "P" in d.matrices:
            P = d.matrices["P"]
            M11 = np.swapaxes(Ac, 1, 2) @ P + P @ Ac + eps * P + Co.T @ Co
            M12 = np.broadcast_to(P @ B @ G + Co.T @ Do, (N, n, m))
            M22 = np.broadcast_to(Do.T @ Do - alpha * np.eye(m), (N, m, m))
            M = np.concatenate([np.concatenate([M11, M12], 2),
                                np.concatenate([np.swapaxes(M12, 1, 2), M22], 2)], 1)  # fmt: skip
        else:
            Ps = d.matrices["P_s"]
            M11 = Ac @ Ps + Ps @ np.swapaxes(Ac, 1, 2) + eps * Ps
            p = C.shape[0]

            def full(X, shape):
                return np.broadcast_to(X, (N, *shape))

            rows = [
                [M11, full(B @ G, (n, m)), full(Ps @ Co.T, (n, p))],
                [full((B @ G).T, (m, n)), full(-alpha * np.eye(m), (m, m)), full(Do.T, (m, p))],
                [full(Co @ Ps, (p, n)), full(Do, (p, m)), full(-np.eye(p), (p, p))],
            ]
            M = np.concatenate([np.concatenate(r, 2) for r in rows], 1)
        return _lam_min(-M) >= mu

    def obsv2(eps1):
        Ao = As - L @ C
        return _lam_min(-(np.swapaxes(Ao, 1, 2) @ R + R @ Ao + eps1 * R)) >= mu

    def ctrl2(eps2):
        if "P" in d.matrices:
            P = d.matrices["P"]
            return _lam_min(-(np.swapaxes(Ac, 1, 2) @ P + P @ Ac + eps2 * P)) >= mu
        Ps = d.matrices["P_s"]
        return _lam_min(-(Ac @ Ps + Ps @ np.swapaxes(Ac, 1, 2) + eps2 * Ps)) >= mu

    return {
        "beta": _bisect(prop3, larger=True),
        "alpha": _bisect(lambda a: prop4(a, d.eps2), larger=False),
        "eps1": _bisect(obsv2, larger=True),
        "eps2": min(_bisect(lambda e: prop4(d.alpha, e), larger=True), _bisect(ctrl2, True)),
    }


@pytest.mark.parametrize(
    "kind", ["codesign paper", "codesign physical", "initial paper", "initial physical"]
)
def test_proven_numbers_match_a_bisection_on_the_papers_matrices(designs, data, kind):
    d = designs[kind]
    assert ("P" in d.matrices) == kind.startswith("codesign")  # both forms are covered
    margin = DEFAULT_MARGIN
    proven = proven_numbers(data, d, margin)
    oracle = _oracle(data, d, VERIFY_FRACTION * margin)
    assert proven == pytest.approx(oracle, rel=1e-7, abs=1e-9)
    # an honest design: every claim follows from its matrices
    assert claims_check(data, d, margin).passed
    assert d.beta <= oracle["beta"] * (1 + CLAIM_RTOL) and d.alpha >= oracle["alpha"] * (
        1 - CLAIM_RTOL
    )


# ---------------------------------------------------- the tolerance and the record
def test_claims_pass_within_claim_rtol_and_fail_beyond(designs, data):
    d = designs["codesign paper"]
    pv = proven_numbers(data, d, DEFAULT_MARGIN)
    assert pv["beta"] > 3.0  # relative, not absolute: scale ~4 tells them apart
    for key, sign in (("beta", 1.0), ("eps1", 1.0), ("alpha", -1.0)):
        for rel, ok in ((0.5 * CLAIM_RTOL, True), (2.0 * CLAIM_RTOL, False)):
            forged = dataclasses.replace(d, **{key: pv[key] * (1 + sign * rel)})
            record = claims_check(data, forged, DEFAULT_MARGIN)
            (slack,) = [v for k, v in record.constant_min_eig.items() if k.startswith(key)]
            assert (slack >= 0) == ok, (key, rel)  # (alpha at its bound leaves no eps2 room)
            if key != "alpha":
                assert record.passed == ok


def test_claims_record_holds_the_relative_slacks(designs, data):
    d = designs["codesign paper"]
    pv = proven_numbers(data, d, DEFAULT_MARGIN)
    record = claims_check(data, d, DEFAULT_MARGIN)
    claimed = {"beta": d.beta, "alpha": d.alpha, "eps1": d.eps1, "eps2": d.eps2}
    expected = {}
    for k, c in claimed.items():
        gap = c - pv[k] if k == "alpha" else pv[k] - c
        expected[f"{k} (proven {pv[k]:.7g}, claimed {c:.7g})"] = (
            gap / max(abs(pv[k]), abs(c)) + CLAIM_RTOL
        )
    assert record.constant_min_eig == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert record.worst == min(expected.values())
    assert record.to_dict() == {
        "margin": 0.0,
        "passed": True,
        "worst": record.worst,
        "condition_names": ["claimed numbers follow from the matrices"],
        "vertex_min_eig": [],
        "sample_min_eig": [],
        "n_samples": 0,
        "constant_min_eig": record.constant_min_eig,
    }
    assert record.describe().startswith("check passed: beta (proven ")
    assert record.describe().endswith("(required >= 0)")


def test_a_claim_nothing_proves_has_slack_minus_inf(designs, data):
    """Q = +I: the state block of Proposition 3 is not positive for any beta."""
    d = designs["codesign paper"]
    forged = dataclasses.replace(d, matrices={**d.matrices, "Q": np.eye(4)})
    assert _oracle(data, forged, VERIFY_FRACTION * DEFAULT_MARGIN)["beta"] == pytest.approx(-1e3)
    record = claims_check(data, forged, DEFAULT_MARGIN)
    (beta_slack,) = [v for k, v in record.constant_min_eig.items() if k.startswith("beta")]
    assert beta_slack == -np.inf and not record.passed


def test_an_indefinite_R_proves_no_rate_and_does_not_raise(designs, data):
    d = designs["codesign paper"]
    forged = dataclasses.replace(d, matrices={**d.matrices, "R": -d.matrices["R"]})
    record = claims_check(data, forged, DEFAULT_MARGIN)
    (eps1_slack,) = [v for k, v in record.constant_min_eig.items() if k.startswith("eps1")]
    assert np.isnan(eps1_slack) and not record.passed


@pytest.mark.parametrize(
    ("claimed", "proven", "upper", "expected"),
    [
        (0.0, 0.0, False, CLAIM_RTOL),  # a zero claim proven exactly: no division by zero
        (0.0, 0.0, True, CLAIM_RTOL),
        (1.0, 2.0, False, 0.5 + CLAIM_RTOL),  # beta claimed 1, proven 2: (2 - 1) / 2
        (1.0, 2.0, True, -0.5 + CLAIM_RTOL),  # alpha claimed 1, proven 2: too small
        (2.0, 1.0, True, 0.5 + CLAIM_RTOL),
        (-2.0, -1.0, False, 0.5 + CLAIM_RTOL),  # scale from magnitudes: |-2|
        (0.0, 4.0, False, 1.0 + CLAIM_RTOL),
        (3.0, -np.inf, False, -np.inf),  # nothing proven: the gap stays unscaled
        (3.0, np.inf, True, -np.inf),
    ],
)
def test_claim_slack_by_hand(claimed, proven, upper, expected):
    assert claim_slack(claimed, proven, upper) == pytest.approx(expected, rel=1e-15, abs=0)


def test_claim_slack_of_an_unproven_nan_is_nan():
    assert np.isnan(claim_slack(1.0, np.nan, False))


def test_an_indefinite_P_proves_no_eps2_and_does_not_raise(designs, data):
    """eq. ctrl2 needs P > 0 (its sup_scalar form is NaN otherwise): eps2 is then NaN, not
    Proposition 4's number alone, and the claims fail."""
    d = designs["codesign paper"]
    P = d.matrices["P"]
    forged = dataclasses.replace(
        d, matrices={**d.matrices, "P": P - 2 * np.linalg.eigvalsh(P)[-1] * np.eye(len(P))}
    )
    assert np.isnan(proven_numbers(data, forged, DEFAULT_MARGIN)["eps2"])
    assert not claims_check(data, forged, DEFAULT_MARGIN).passed


# ------------------------------------------------------------ sup_scalar itself
def _sup_brute(N: np.ndarray, W: np.ndarray) -> float:
    """sup {t : N - t W >= 0} by bisection (W >= 0): -inf if no t works."""
    if np.linalg.eigvalsh(N - (-1e6) * W)[0] < 0:
        return -np.inf
    return _bisect(lambda t: np.linalg.eigvalsh(N - t * W)[0] >= 0, True, -1e6, 1e6)


def _random_psd(rng, k, scale=1.0):
    X = rng.normal(size=(k, k))
    return scale * (X @ X.T + 0.5 * np.eye(k))


@pytest.mark.parametrize("seed", range(4))
def test_sup_scalar_against_bisection_with_a_state_block(seed):
    rng = np.random.default_rng(seed)
    d, j = 5, 2  # W lives on the last two indices: a Schur complement on the first three
    W = np.zeros((d, d))
    W[d - j :, d - j :] = _random_psd(rng, j)
    Ns = []
    for _ in range(3):
        N = _random_psd(rng, d, 2.0)
        N[: d - j, d - j :] += rng.normal(size=(d - j, j))  # couple the blocks
        N[d - j :, : d - j] = N[: d - j, d - j :].T
        if np.linalg.eigvalsh(N[: d - j, : d - j])[0] <= 0:
            N[: d - j, : d - j] += np.eye(d - j)
        Ns.append(N)
    got = sup_scalar(np.array(Ns), W)
    ref = [_sup_brute(N, W) for N in Ns]
    np.testing.assert_allclose(got, ref, rtol=1e-8)
    # with W on every index there is no Schur complement: the generalised eigenvalue
    Wf = _random_psd(rng, d)
    np.testing.assert_allclose(
        sup_scalar(np.array(Ns), Wf), [_sup_brute(N, Wf) for N in Ns], rtol=1e-8
    )


def test_sup_scalar_special_cases():
    W = np.diag([0.0, 0.0, 1.0])
    # the block W does not touch is not positive (indefinite, or singular): no t works
    indefinite = np.diag([1.0, -0.5, 3.0])
    singular = np.diag([1.0, 0.0, 3.0])
    good = np.diag([1.0, 2.0, 3.0])
    out = sup_scalar(np.array([indefinite, singular, good]), W)
    assert out[0] == -np.inf and out[1] == -np.inf and out[2] == pytest.approx(3.0, rel=1e-14)
    # W not definite on its support (here indefinite): the form does not apply, NaN
    bad = np.diag([0.0, 1.0, -1.0])
    assert np.isnan(sup_scalar(np.array([good, good]), bad)).all()
    assert sup_scalar(np.array([good, good]), bad).shape == (2,)


# -------------------------------------------------------- the re-verification margin
def _plant(C, D):
    return SimpleNamespace(C=np.atleast_2d(C), D=np.atleast_2d(D))


def test_reverify_margin_in_output_units():
    # ||[C, D]||_2 = 0.5 (spectral; the Frobenius norm is 0.5 sqrt 2): margin 1e-6 * 0.25
    small = _plant([[0.5, 0.0], [0.0, 0.5]], [[0.0], [0.0]])
    assert reverify_margin(small, {}) == pytest.approx(DEFAULT_MARGIN * 0.25, rel=1e-12)
    # outputs of norm >= 1 keep the default; an all-zero output too
    assert reverify_margin(_plant([[3.0, 0.0]], [[0.0]]), {}) == DEFAULT_MARGIN
    assert reverify_margin(_plant([[0.0, 0.0]], [[0.0]]), {}) == DEFAULT_MARGIN
    # a caller's margin replaces the default (also upwards)
    assert reverify_margin(small, {}, 1e-3) == 1e-3
    with pytest.raises(wm.InvalidInputError, match="^margin"):
        reverify_margin(small, {}, -1.0)


@pytest.mark.parametrize(
    "options, expected",
    [
        ({"margin": 1e-3}, 1e-3),  # a larger recorded margin makes the check stricter
        ({"margin": 1e-9}, DEFAULT_MARGIN),  # ... a smaller one never looser
        ({"verified_margin": 2e-3, "margin": 5.0}, 2e-3),  # the original units' one first
        ({"margin": None}, DEFAULT_MARGIN),
        ({"margin": float("nan")}, DEFAULT_MARGIN),
        ({"margin": float("inf")}, DEFAULT_MARGIN),
        ({"margin": True}, DEFAULT_MARGIN),  # a bool is not a number here
        ({"margin": "1e-3"}, DEFAULT_MARGIN),
        ({"margin": 3}, 3.0),
    ],
)
def test_reverify_margin_takes_only_a_finite_recorded_number(options, expected):
    assert reverify_margin(_plant([[1.0, 0.0]], [[1.0]]), options) == expected


def test_gain_bounds_use_the_spectral_norm_on_a_two_input_plant():
    """||K||_2 <= K_max < ||K||_F: only the spectral norm (docs/codesign.md, Section 5) passes."""
    from wmcasadi.design._limits import BOUND_RTOL, Bounds, limits_checks

    plant = wm.plants.linear_plant(-np.eye(2), np.eye(2), np.eye(2), np.eye(2))
    data = PolytopeData(wm.JacobianPolytope.from_box(plant, -np.inf, np.inf), 10, 0)
    K = np.diag([3.0, 4.0])  # spectral norm 4, Frobenius norm 5
    L = np.array([[1.0, 1.0], [1.0, 1.0]])  # spectral norm 2, Frobenius norm 2
    G = np.eye(2)
    record = limits_checks(data, K, L, G, Bounds.checked(K_max=4.5, L_max=2.5), DEFAULT_MARGIN)[
        "gain bounds"
    ]
    assert record.passed
    slack = record.constant_min_eig
    assert slack["K_max - ||K||_2"] == pytest.approx(4.5 * (1 + BOUND_RTOL) - 4.0, rel=1e-12)
    assert slack["L_max - ||L||_2"] == pytest.approx(2.5 * (1 + BOUND_RTOL) - 2.0, rel=1e-12)
    tight = limits_checks(data, K, L, G, Bounds.checked(K_max=3.9), DEFAULT_MARGIN)
    assert not tight["gain bounds"].passed


@pytest.mark.parametrize("kind", ["codesign paper", "initial paper"])
def test_reverify_records_name_each_condition_and_its_constants(designs, robot_poly, kind):
    # each record says which condition it checked and holds the matrices it needs positive
    d = designs[kind]
    checks = d.reverify(robot_poly)
    X = "P" if "P" in d.matrices else "P_s"
    Pm, Q, R = d.matrices[X], d.matrices["Q"], d.matrices["R"]
    names = {k: v.condition_names for k, v in checks.items() if k != "claims"}
    assert names == {
        "detection": ("Proposition 3",),
        "performance": ("Proposition 4",),
        "observer": ("Lemma 3 (obsv2)",),
        "controller": ("Lemma 3 (ctrl2)",),
    }
    P_min = float(np.linalg.eigvalsh(Pm)[0])
    assert checks["performance"].constant_min_eig == pytest.approx({X: P_min}, rel=1e-9)
    assert checks["controller"].constant_min_eig == pytest.approx({X: P_min}, rel=1e-9)
    Q_min = float(np.linalg.eigvalsh(-Q)[0])
    assert checks["detection"].constant_min_eig == pytest.approx({"-Q": Q_min}, rel=1e-9)
    assert checks["observer"].constant_min_eig == pytest.approx(
        {"R": float(np.linalg.eigvalsh(R)[0])}, rel=1e-9
    )
