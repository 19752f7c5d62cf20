"""Long checks (``python -m pytest -m slow``): many random linear plants against oracles."""

from __future__ import annotations

import numpy as np
import pytest

import wmcasadi as wm

pytestmark = pytest.mark.slow


def _sweep(A, B, C, D):
    n = A.shape[0]
    ws = np.concatenate([[0.0], np.logspace(-3, 4, 6000)])
    sv = np.array(
        [
            np.linalg.svd(C @ np.linalg.solve(1j * w * np.eye(n) - A, B) + D, compute_uv=False)
            for w in ws
        ]
    )
    return float((sv[:, 0] ** 2).max()), float((sv[:, -1] ** 2).min())


@pytest.mark.parametrize("seed", range(40))
def test_random_linear_plants(seed):
    rng = np.random.default_rng(1000 + seed)
    n, m = int(rng.integers(1, 5)), int(rng.integers(1, 3))
    p = m  # square, so the lower gain can be positive
    A = rng.normal(size=(n, n))
    A -= (np.linalg.eigvals(A).real.max() + rng.uniform(0.2, 2.0)) * np.eye(n)
    B, C, D = rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))
    poly = wm.JacobianPolytope.from_box(wm.plants.linear_plant(A, B, C, D), -np.inf, np.inf)
    hi, lo = _sweep(A, B, C, D)
    up = wm.upper_incremental_gain(poly)
    assert up.success and up.value >= hi * (1 - 1e-4) and up.value <= hi * 1.01 + 1e-6
    low = wm.lower_incremental_gain(poly)
    assert low.success and low.value <= lo * (1 + 1e-6) + 1e-9
    zeros = np.linalg.eigvals(A - B @ np.linalg.solve(D, C)).real.max()
    if zeros < -0.05:  # minimum phase: the certificate reaches the frequency-domain bound
        assert low.value >= lo * 0.99 - 1e-6
