"""Each LMI solve runs with the settings it reports, whatever the same problem ran with before.

cvxpy re-solves a problem on its cached Clarabel solver, whose settings stay those of the
previous solve unless given again (cvxpy issue #2788, seen on cvxpy 1.9.3): a solve with
``max_iter=1`` made every later solve of that problem stop after one iteration, and a
fallback solve carried its settings into the next one.  ``certify.lmi`` gives every key an
earlier solve of the problem set again, at Clarabel's default.
"""

from __future__ import annotations

import clarabel
import cvxpy as cp
import numpy as np

from wmcasadi.certify.lmi import solve


def _lmi() -> cp.Problem:
    A = np.array([[-1.0, 2.0, 0.0], [0.0, -1.0, 3.0], [0.0, 0.0, -2.0]])
    P = cp.Variable((3, 3), symmetric=True)
    return cp.Problem(cp.Minimize(cp.trace(P)), [P >> np.eye(3), A.T @ P + P @ A << -np.eye(3)])


def test_a_solve_does_not_inherit_the_settings_of_the_previous_one():
    problem = _lmi()
    stopped = solve(problem, solver_options={"max_iter": 1})
    assert stopped.status != "optimal" and "'max_iter': 1" in stopped.message
    again = solve(problem)
    assert again.status == "optimal", again.message
    assert again.iterations is not None and again.iterations > 1
    assert f"'max_iter': {clarabel.DefaultSettings().max_iter}" in again.message


def test_the_message_names_the_settings_the_solver_was_given():
    info = solve(_lmi(), solver_options={"max_iter": 1})
    # the base setting (one thread) and the caller's
    assert "'max_threads': 1" in info.message and "'max_iter': 1" in info.message
