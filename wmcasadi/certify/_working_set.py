"""Vertex conditions by constraint generation: solve on a working set of vertices, check the
rest in numpy, add the violated ones, re-solve (docs/lmi_scale.md).

A batched vertex condition (:func:`._vertex_lmi.vertex_psd`) marks its constraint with the
data to impose it on any subset ``W`` of the vertices. :func:`solve_on_working_sets` solves
the problem with every marked condition on its working set only (a relaxation: infeasible
there means infeasible, and its optimum bounds the full one), evaluates every condition at
all vertices at the solution (one batched ``eigvalsh``), and adds the vertices where a
condition is worse than on the working set itself. It ends when no vertex outside is worse
than the solver's own result on the vertices it was given: the solution then satisfies the
full problem to the solver's accuracy, and is optimal for it (it is optimal for a
relaxation and feasible). Each certificate is still accepted only by the caller's
independent check at every vertex and sampled state (:mod:`.verification`).

The working set lives on the problem (re-solves with new Parameter values start from it and
reuse its compiled restriction while it does not grow).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from .verification import SolveInfo

__all__ = ["MIN_VERTICES", "VertexCondition", "solve_on_working_sets", "vertex_condition"]

#: Constraint generation for a condition over at least this many vertices (fewer: the
#: whole set is one solve, as before).
MIN_VERTICES = 32
#: At most this fraction of the working set (and at least 4) is added per round.
GROWTH = 0.5
#: Attribute of a cvxpy constraint that carries its :class:`VertexCondition`.
ATTR = "wmcasadi_vertex_condition"
#: A vertex outside the working set is added when its smallest eigenvalue is below the worst
#: one on the working set (the solver's own accuracy, if negative, else 0) by more than the
#: rounding error of ``eigvalsh``, this times ``N eps`` times the largest eigenvalue.
SLACK = 10.0


@dataclass
class VertexCondition:
    """``M(A_v) >> lower`` at every vertex ``v``, imposable on a subset of the vertices.

    ``full`` is the batched ``(V, N, N)`` expression ``M(A_v) - lower`` (evaluated, never
    compiled); ``restrict(W)`` returns the constraints at the vertices ``W``.
    """

    full: Any
    restrict: Callable[[list[int]], list[Any]]
    initial: tuple[int, ...]
    working: list[int] = field(default_factory=list)

    @property
    def n_vertices(self) -> int:
        return int(self.full.shape[0])

    def eigs(self) -> FloatArray:
        """Eigenvalues of ``M(A_v) - lower`` at every vertex (rows ascending), at the
        variables' current values: one batched ``eigvalsh``."""
        M = np.asarray(self.full.value, dtype=np.float64)
        return np.asarray(np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, -1, -2))))

    def violated(self) -> list[int]:
        """Vertices outside the working set, worst first, where the condition is worse than
        on the working set (beyond rounding, :data:`SLACK`)."""
        w = self.eigs()
        lam = w[:, 0]
        err = SLACK * w.shape[1] * np.finfo(np.float64).eps * float(np.abs(w).max())
        floor = min(0.0, float(lam[self.working].min())) - err
        out = np.setdiff1d(np.flatnonzero(lam < floor), self.working)
        return [int(v) for v in out[np.argsort(lam[out])]]


def vertex_condition(con: Any) -> VertexCondition | None:
    """The :class:`VertexCondition` a constraint carries, or None."""
    return getattr(con, ATTR, None)


def mark(con: Any, cond: VertexCondition) -> Any:
    """Attach ``cond`` to the constraint ``con`` (when its vertices are many enough)."""
    if cond.n_vertices >= MIN_VERTICES:
        setattr(con, ATTR, cond)
    return con


def _restricted(problem: cp.Problem) -> cp.Problem:
    """``problem`` with every marked condition on its working set."""
    cons: list[Any] = []
    for con in problem.constraints:
        cond = vertex_condition(con)
        cons += [con] if cond is None else cond.restrict(cond.working)
    return cp.Problem(problem.objective, cons)


def solve_on_working_sets(
    problem: cp.Problem, solve_once: Callable[[cp.Problem], SolveInfo]
) -> SolveInfo:
    """Solve ``problem`` by constraint generation over its marked vertex conditions.

    ``solve_once`` solves one (restricted) problem. An ``optimal_inaccurate`` end grows the
    working set like an optimal one and, when no vertex is violated, is returned as the
    full problem's end (the caller treats it as it would the full problem's). When a
    restriction is not solved otherwise (a solver failure or limit, or unbounded), this call
    solves ``problem`` itself, on all vertices (the working set stays for the next call).
    Returns the last solve's status with the times and iterations summed over the rounds;
    ``problem.status`` and ``problem.value`` are those of the last solve.
    """
    conds = [c for c in map(vertex_condition, problem.constraints) if c is not None]
    state = getattr(problem, ATTR, None)
    if state is None:
        for c in conds:
            c.working = sorted(c.initial)
        state = {}
        setattr(problem, ATTR, state)
    total = _Total()
    while True:
        # rebuilt when a set grew, here or in another problem sharing a condition
        sets = [tuple(c.working) for c in conds]
        if state.get("sets") != sets:
            state["problem"], state["sets"] = _restricted(problem), sets
        info = total.add(solve_once(state["problem"]))
        if info.status.startswith("infeasible"):  # so is the full problem
            return total.info(_publish(problem, state["problem"], info))
        # an inaccurate end still leaves a point: its violators grow the set as well, and
        # without any it stands for the full problem's (inaccurate) solution
        solved = info.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        grown = solved and _grow(conds)
        if not solved:  # not solved, or unbounded: all vertices, this once
            return total.info(total.add(solve_once(problem)))
        if not grown:
            return total.info(_publish(problem, state["problem"], info))


def _publish(problem: cp.Problem, solved: cp.Problem, info: SolveInfo) -> SolveInfo:
    """Give ``problem`` the status and optimal value of its restriction ``solved`` (the
    variables, shared, already hold the solution), so that ``problem.status`` and
    ``problem.value`` read as after a solve on all vertices. cvxpy keeps both in private
    attributes, set here."""
    problem._status = solved.status
    problem._value = solved._value
    return info


def _grow(conds: list[VertexCondition]) -> bool:
    """Add the worst violated vertices of each condition; False if none is violated."""
    grown = False
    for c in conds:
        if c.full.value is None:
            return False
        bad = c.violated()
        # a few of the worst per round: the active vertices are few (Helly: at most one more
        # than the number of scalar unknowns), most violators are not
        if bad:
            c.working = sorted({*c.working, *bad[: max(4, int(GROWTH * len(c.working)))]})
            grown = True
    return grown


class _Total:
    """Times and iterations summed over the rounds of one solve."""

    def __init__(self) -> None:
        self.compile_time = self.solve_time = 0.0
        self.iterations = 0

    def add(self, info: SolveInfo) -> SolveInfo:
        self.compile_time += info.compile_time
        self.solve_time += info.solve_time
        self.iterations += info.iterations or 0
        return info

    def info(self, last: SolveInfo) -> SolveInfo:
        """``last``'s status and message with the summed times."""
        return SolveInfo(
            last.status, last.solver, self.compile_time, self.solve_time, self.iterations,
            last.message,
        )  # fmt: skip
