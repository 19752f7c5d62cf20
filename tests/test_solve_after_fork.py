"""An LMI solve in a forked worker after the parent solved a large one (Clarabel's threads).

Clarabel's sparse LDL runs in a rayon thread pool; a forked child inherits the pool without
its threads, and a parallel factorisation there waited forever. ``wmcasadi reproduce`` forks
its workers after the designs were solved in the parent, and they compute thresholds.
"""

from __future__ import annotations

import multiprocessing

import cvxpy as cp
import numpy as np

from wmcasadi.certify.lmi import solve


def _lyapunov_lmi(n: int = 40) -> cp.Problem:
    """min trace X s.t. A'X + XA <= -I, X >= 0: large enough for a parallel factorisation."""
    rng = np.random.default_rng(0)
    A = -2.0 * np.eye(n) + 0.3 * rng.standard_normal((n, n)) / np.sqrt(n)
    X = cp.Variable((n, n), symmetric=True)
    return cp.Problem(cp.Minimize(cp.trace(X)), [A.T @ X + X @ A << -np.eye(n), X >> 0])


def _child(out: multiprocessing.Queue) -> None:
    out.put(solve(_lyapunov_lmi()).status)


def test_a_forked_worker_solves_after_the_parent():
    assert solve(_lyapunov_lmi()).status == "optimal"
    ctx = multiprocessing.get_context("fork")
    out = ctx.Queue()
    child = ctx.Process(target=_child, args=(out,))
    child.start()
    child.join(timeout=120)  # about 1 s when it works; it never returned before
    if child.is_alive():
        child.kill()
        child.join()
        raise AssertionError("the LMI solve in the forked worker hung")
    assert child.exitcode == 0 and out.get(timeout=5) == "optimal"


def test_the_threads_setting_can_still_be_given():
    info = solve(_lyapunov_lmi(6), solver_options={"max_threads": 2})
    assert info.status == "optimal"
