"""An LMI solve runs with the settings its message names, the earlier solves' included.

cvxpy re-solves a problem on its cached Clarabel solver, whose settings stay those of the
previous solve unless given again (cvxpy issue #2788, seen on cvxpy 1.9.3). ``certify.lmi``
makes that explicit: a problem's later solves are given the settings of its earlier ones
(a fallback's stay in effect for the rest of a bisection), and each message names them.
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from wmcasadi.certify.lmi import solve
from wmcasadi.exceptions import InvalidInputError


def _lmi() -> cp.Problem:
    A = np.array([[-1.0, 2.0, 0.0], [0.0, -1.0, 3.0], [0.0, 0.0, -2.0]])
    P = cp.Variable((3, 3), symmetric=True)
    return cp.Problem(cp.Minimize(cp.trace(P)), [P >> np.eye(3), A.T @ P + P @ A << -np.eye(3)])


def test_the_message_names_the_settings_the_solver_was_given():
    info = solve(_lmi(), solver_options={"max_iter": 1})
    assert info.status != "optimal"
    # the base setting (one thread) and the caller's
    assert "'max_threads': 1" in info.message and "'max_iter': 1" in info.message


def test_a_problems_later_solves_keep_its_earlier_settings_and_say_so():
    problem = _lmi()
    solve(problem, solver_options={"max_iter": 1})
    again = solve(problem, solver_options={})  # no fallback: one solve
    assert again.status != "optimal" and "'max_iter': 1" in again.message
    more = solve(problem, solver_options={"max_iter": 50})
    assert more.status == "optimal" and "'max_iter': 50" in more.message
    assert more.iterations is not None and more.iterations > 1
    fresh = solve(_lmi())  # another problem starts from the defaults
    assert fresh.status == "optimal" and "max_iter" not in fresh.message


def test_the_earlier_settings_stay_where_cvxpy_builds_a_new_solver():
    # Clarabel cannot change equilibrate_enable on update: cvxpy builds a new solver from
    # the given settings alone, which would have dropped max_iter = 1
    problem = _lmi()
    solve(problem, solver_options={"max_iter": 1})
    again = solve(problem, solver_options={"equilibrate_enable": False})
    assert again.status != "optimal" and again.iterations == 1
    assert "'max_iter': 1" in again.message and "'equilibrate_enable': False" in again.message


def test_refused_settings_are_not_kept():
    problem = _lmi()
    with pytest.raises(InvalidInputError, match="refused by CLARABEL"):
        solve(problem, solver_options={"no_such_setting": 1})
    assert solve(problem, solver_options={}).status == "optimal"
