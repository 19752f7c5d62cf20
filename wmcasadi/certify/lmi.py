"""Solving the LMIs with cvxpy (Clarabel by default); the check is in :mod:`.verification`."""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import cvxpy as cp

from ..exceptions import InvalidInputError
from ._working_set import solve_on_working_sets, vertex_condition
from .verification import SolveInfo

__all__ = [
    "BASE_OPTIONS",
    "FALLBACK_OPTIONS",
    "MARGIN_TRIES",
    "check_solver",
    "failure_reason",
    "is_infeasible",
    "solve",
    "with_margin_retries",
]

T = TypeVar("T")

#: Margin factors tried in turn while a solved certificate fails its independent check.
MARGIN_TRIES = (1.0, 10.0, 100.0)

#: Retries for an "inaccurate" end with the default settings, per solver. On the degenerate
#: optima of these LMIs Clarabel's duality gap can stall near 1e-5 while the residuals are
#: ~1e-13 and the dual residual ~1e-8 (seen on Algorithm 1's iterates). First retry without
#: equilibration, then with the gap tolerance at 1e-5 and the residual tolerance at 1e-7.
#: This only trades optimality digits: a certificate is accepted only by the independent
#: eigenvalue check, whose margin (default 1e-7) does not depend on the solver's residuals.
FALLBACK_OPTIONS: dict[str, tuple[dict[str, Any], ...]] = {
    "CLARABEL": (
        {"equilibrate_enable": False},
        {"tol_gap_abs": 1e-5, "tol_gap_rel": 1e-5, "tol_feas": 1e-7},
    ),
}


#: Settings every solve starts from, per solver (``solver_options`` override them).
#: Clarabel runs single-threaded: its sparse LDL (faer) works in a rayon thread pool that a
#: forked process inherits without its threads, so a solve in a Monte-Carlo or reproduce
#: worker, forked after the parent had solved a large LMI, waited forever (docs/lmi_scale.md);
#: on these problem sizes one thread was also as fast (a 40-state Lyapunov LMI: 1.13 s
#: against 1.29 s on two threads).
BASE_OPTIONS: dict[str, dict[str, Any]] = {"CLARABEL": {"max_threads": 1}}


def solve(
    problem: cp.Problem,
    *,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
) -> SolveInfo:
    """Solve ``problem`` and return its :class:`SolveInfo`; never raises on solver failure.

    With no ``solver_options``, an ``optimal_inaccurate`` end or a solver failure is retried
    with the settings of :data:`FALLBACK_OPTIONS` (the status must then be ``optimal`` in its
    own right).
    """
    if any(vertex_condition(c) is not None for c in problem.constraints):
        return solve_on_working_sets(problem, lambda p: _solve_retrying(p, solver, solver_options))
    return _solve_retrying(problem, solver, solver_options)


def _solve_retrying(
    problem: cp.Problem, solver: str, solver_options: Mapping[str, Any] | None
) -> SolveInfo:
    tries = [dict(solver_options or {})]
    if solver_options is None:
        tries += [dict(o) for o in FALLBACK_OPTIONS.get(solver.upper(), ())]
    compile_time = solve_time = 0.0
    info: SolveInfo | None = None
    for opts in tries:
        info = _solve_once(problem, solver, opts)
        compile_time += info.compile_time
        solve_time += info.solve_time
        if info.status not in (cp.OPTIMAL_INACCURATE, "solver_error"):
            break
    assert info is not None
    return SolveInfo(info.status, solver, compile_time, solve_time, info.iterations, info.message)


#: Where a Problem keeps the Clarabel settings its solves were given (see :func:`_settings`).
_KEPT = "_wmcasadi_clarabel_settings"


def _settings(problem: cp.Problem, solver: str, opts: dict[str, Any]) -> dict[str, Any]:
    """What a solve of ``problem`` gives ``solver``: :data:`BASE_OPTIONS`, for Clarabel the
    settings the earlier solves of the same problem were given (a fallback's stay in
    effect), and ``opts`` over them.

    This is a policy of ours, stated in each solve's message.  cvxpy re-solves a problem on
    its cached Clarabel solver, which keeps the settings not given again (cvxpy #2788), but
    only when Clarabel allows the update; otherwise (a data update not allowed, or a
    setting Clarabel cannot change on update, such as ``equilibrate_enable``) it builds a
    new solver from the given settings alone.  Keeping every earlier setting makes the
    settings independent of that path and of the cvxpy version.  Resetting them to the
    defaults instead made the robot's default design certify 0.572 where this gives 0.416
    (docs/lmi_scale.md, Sec. 6)."""
    used = {**BASE_OPTIONS.get(solver.upper(), {}), **opts}
    if solver.upper() != "CLARABEL":
        return used
    return {**problem.__dict__.get(_KEPT, {}), **used}


def _solve_once(problem: cp.Problem, solver: str, opts: dict[str, Any]) -> SolveInfo:
    t0 = time.perf_counter()
    message = ""
    used = _settings(problem, solver, opts)
    try:
        with warnings.catch_warnings():
            # cvxpy warns on inaccurate solutions; the status says it and is acted on
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            # a batched vertex LMI (certify._vertex_lmi) is canonicalised by the SCIPY backend
            warnings.filterwarnings("ignore", message=".*don't support CPP backend")
            problem.solve(solver=solver, **used)
        status = str(problem.status)
    except cp.error.SolverError as exc:
        status, message = "solver_error", str(exc)
    except (TypeError, OverflowError) as exc:
        # Clarabel refuses an unknown or wrong-typed setting with a bare TypeError, and a
        # negative count (max_iter=-3) with an OverflowError of its Rust conversion
        raise InvalidInputError(f"solver_options {opts} are refused by {solver}: {exc}") from exc
    if solver.upper() == "CLARABEL":  # kept once Clarabel took them (not after a refusal)
        problem.__dict__[_KEPT] = used
    wall = time.perf_counter() - t0
    stats = problem.solver_stats if status != "solver_error" else None
    solve_time = float(stats.solve_time) if stats is not None and stats.solve_time else 0.0
    return SolveInfo(
        status=status,
        solver=solver,
        compile_time=max(wall - solve_time, 0.0),
        solve_time=solve_time,
        iterations=None if stats is None else stats.num_iters,
        message=message + (f" (options {used})" if used else ""),
    )


@functools.cache
def _installed_solvers() -> tuple[str, ...]:
    return tuple(cp.installed_solvers())


def failure_reason(info: SolveInfo) -> str:
    """What a non-optimal status means, with the next step for the user."""
    if info.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        return f"infeasible (status {info.status!r})"
    if info.status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        return f"unbounded (status {info.status!r})"
    extra = f": {info.message}" if info.message else ""
    return (
        f"not solved (status {info.status!r}{extra}); this is not a proof of infeasibility: "
        "adjust solver_options (max_iter, tolerances), rescale the plant, or try another solver"
    )


def is_infeasible(info: SolveInfo) -> bool:
    """True for the infeasible statuses only (not for solver failures or limits)."""
    return info.status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE)


def with_margin_retries(margin: float, attempt: Callable[[float], tuple[T, bool]]) -> T:
    """Run ``attempt(mu)`` at ``mu = margin``, then 10x and 100x, until it says it is done.

    ``attempt`` returns ``(outcome, done)``; it is done when its certificate passed the
    independent check, or when the solve failed (a larger margin cures neither). A check
    fails when the solver's residuals are of the size of the margin (large certificates),
    which a larger margin does cure. Returns the last outcome.
    """
    outcome, done = attempt(margin * MARGIN_TRIES[0])
    for factor in MARGIN_TRIES[1:]:
        if done:
            break
        outcome, done = attempt(margin * factor)
    return outcome


def check_solver(solver: Any, solver_options: Any) -> None:
    """Refuse a solver name that is not a string or not an installed cvxpy solver, or
    options that are not a mapping."""
    if not isinstance(solver, str):
        raise InvalidInputError(f"solver must be a cvxpy solver name (str); got {solver!r}")
    if solver.upper() not in _installed_solvers():
        raise InvalidInputError(
            f"solver {solver!r} is not an installed cvxpy solver; installed: "
            f"{', '.join(_installed_solvers())}"
        )
    if solver_options is not None and not isinstance(solver_options, Mapping):
        raise InvalidInputError(
            f"solver_options must be a mapping of option names to values or None; got "
            f"{type(solver_options).__name__}"
        )
