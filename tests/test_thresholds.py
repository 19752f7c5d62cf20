"""Theorem 1 threshold and the ISS bound it rests on: exact on a scalar case, argument
checks, and the empirical quantile on arrays."""

from __future__ import annotations

import numpy as np
import pytest

import wmcasadi as wm


def test_scalar_bound_is_the_exact_ultimate_bound():
    # xt' = -a xt + omega - l nu: certificate R = 1, eps1 = 2 a; sup |xt| = (w + l v) / a.
    a, l, w, v = 1.5, 2.0, 0.1, 0.05
    xt = wm.observer_error_bound([[l]], [[1.0]], 2 * a, w, v)
    assert xt == pytest.approx((w + l * v) / a)
    th = wm.theoretical_threshold([[3.0]], [[l]], [[1.0]], 2 * a, w, v)
    assert th.threshold == pytest.approx((3.0 * xt + v) ** 2)
    assert (th.xtilde_bar, th.w_bar, th.v_bar, th.eps1) == (pytest.approx(xt), w, v, 2 * a)


def test_bound_is_invariant_to_scaling_R_and_grows_with_conditioning():
    L = np.array([[1.0], [0.5]])
    base = wm.observer_error_bound(L, np.eye(2), 1.0, 0.1, 0.05)
    assert wm.observer_error_bound(L, 7 * np.eye(2), 1.0, 0.1, 0.05) == pytest.approx(base)
    assert wm.observer_error_bound(L, np.diag([1.0, 9.0]), 1.0, 0.1, 0.05) > base


def test_uniform_noise_euclidean_bounds():
    assert wm.UniformNoise(0.05, 0.05).euclidean_bounds(4, 1) == pytest.approx((0.1, 0.05))
    assert wm.UniformNoise([0.03, 0.04], 0.0).euclidean_bounds(2, 3) == pytest.approx((0.05, 0))


@pytest.mark.parametrize(
    "R, eps1, match",
    [
        ([[1.0, 0.2], [0.0, 1.0]], 1.0, "symmetric"),
        ([[1.0, 0.0], [0.0, -1.0]], 1.0, "positive definite"),
        (np.eye(2), 0.0, "eps1"),
        (np.eye(3), 1.0, "Incompatible dimensions of L"),
    ],
)
def test_bad_certificates_refused(R, eps1, match):
    with pytest.raises(wm.InvalidInputError, match=match):
        wm.observer_error_bound([[1.0], [0.5]], R, eps1, 0.1, 0.05)


def test_empirical_threshold_on_arrays():
    g = np.tile(np.arange(1.0, 101.0)[:, None], (1, 5))  # run i has max g = i + 1
    assert wm.empirical_threshold(g, 0.05) == 96.0  # 5 of 100 runs exceed it
    t = np.linspace(0, 4, 5)
    g2 = np.zeros((10, 5))
    g2[:, 0] = 100.0  # an early transient outside t_range is ignored
    g2[:, 3] = np.arange(10)
    assert wm.empirical_threshold(g2, 0.2, t_range=(1.0, 4.0), timepts=t) == 8.0
    with pytest.raises(wm.InvalidInputError, match="at least 99 runs"):
        wm.empirical_threshold(g2, 0.01)
    with pytest.raises(wm.InvalidInputError, match=r"in \(0, 1\)"):
        wm.empirical_threshold(g2, 1.5)


def test_empirical_threshold_covers_new_runs():
    """Split-sample check: with 11 runs and p = 0.1 a new run alarms at most ~10% of the time."""
    rng = np.random.default_rng(7)
    hits = 0
    trials = 4000
    for _ in range(trials):
        peaks = rng.exponential(size=12)
        th = wm.empirical_threshold(peaks[:11, None], 0.1)
        hits += peaks[11] > th
    assert hits / trials <= 0.1 + 3 * np.sqrt(0.1 * 0.9 / trials)
