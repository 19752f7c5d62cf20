"""Design algorithms: initial design (Algorithm 2, step 1), Algorithm 1 and Algorithm 2.

* :func:`initial_design`: K, P_s from Proposition 4 (LMI in P_s, Y = K P_s, G), L, R from
  Lemma 3 (LMI in R, W = R L for a fixed rate), then Q and beta from Proposition 3.
* :func:`design_watermark_gain`: Algorithm 1 with Proposition 5's iterative LMI (K, L fixed).
* :func:`codesign`: Algorithm 2 with the convex-concave formulation of
  :mod:`wmcasadi.design_lmis` (G, K, L together; ``docs/codesign.md``).

Every iterate is verified against the original conditions (:mod:`wmcasadi.design_check`)
before it is accepted; interrupting (Ctrl-C) returns the best verified design so far.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np
from tqdm.auto import tqdm

from ._validation import FloatArray, as_matrix, check_positive
from .analysis import (
    _MARGIN_TRIES,
    CERTIFICATE_NORM_BOUND,
    _Setup,
    detection_gain,
    performance_gain,
    zero_dynamics_hint,
)
from .conditions import detection_system, performance_condition_dual
from .design_check import all_passed, verify_design, worst
from .design_lmis import (
    Linearisation,
    PlainLinearisation,
    SplitParams,
    balance,
    detection_ccp,
    he,
    observer_rate_lmi,
    performance_ccp,
)
from .design_result import DesignResult, IterationRecord
from .exceptions import InfeasibleDesignError, InvalidInputError
from .gains import Gains
from .lmi import DEFAULT_MARGIN, SolveInfo, bmat, solve, symmetrize

if TYPE_CHECKING:
    from .polytope import JacobianPolytope

__all__ = ["initial_design", "design_watermark_gain", "codesign"]

_OUTPUTS = ("paper", "physical")


def _check_common(alpha: float, output: str) -> float:
    a = check_positive("alpha", alpha)
    if output not in _OUTPUTS:
        raise InvalidInputError(f"output must be one of {_OUTPUTS}; got {output!r}")
    return a


def _vars_P_s(s: _Setup) -> tuple[int, int, int]:
    return s.plant.n_states, s.plant.n_inputs, s.plant.n_outputs


def initial_design(
    poly: JacobianPolytope,
    *,
    alpha: float,
    G: Any = 1.0,
    eps: float = 1e-3,
    eps1: float = 0.5,
    output: str = "paper",
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
) -> DesignResult:
    """Step 1 of Algorithm 2: K, L for a given G, then beta (Proposition 3).

    Parameters
    ----------
    poly : JacobianPolytope
        Jacobian polytope of the plant.
    alpha : float
        Performance bound of Proposition 4 (> 0).
    G : array_like
        Initial watermark gain (scalar or (m, m)); scaled down to the largest feasible
        multiple if it cannot meet ``alpha`` (the result's message says so).
    eps : float
        Proposition 4's ``eps`` (also the certified controller rate eps2).
    eps1 : float
        Observer rate of Lemma 3 (eq. obsv2) used to design L.
    output : {"paper", "physical"}
        Performance output of Proposition 4 (see :func:`wmcasadi.analysis.performance_gain`).

    Raises
    ------
    InfeasibleDesignError
        If no K satisfies Proposition 4 even with G = 0 (the loop cannot be stabilised on the
        polytope), or no L reaches the rate ``eps1``; the message says what to relax.
    """
    alpha = _check_common(alpha, output)
    check_positive("eps", eps)
    check_positive("eps1", eps1)
    s = _Setup(poly, n_samples, seed)
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    G0 = as_matrix("G", np.eye(m) * G if np.ndim(G) == 0 else G, (m, m))

    # Controller: Proposition 4 in (P_s, Y = K P_s, scale) for G = scale * G0, largest scale <= 1.
    Ps = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    scale = cp.Variable()
    cons = [Ps >> margin * np.eye(n), scale <= 1.0, scale >= 0.0]
    for A in s.vertices:
        CPs = C @ Ps - D @ Y if output == "paper" else C @ Ps
        Dcl = D @ G0 * scale if output == "paper" else np.zeros((p, m))
        M = performance_condition_dual(A @ Ps - B @ Y, B @ G0 * scale, CPs, Dcl, Ps, alpha, eps)
        cons.append(M >> margin * np.eye(n + m + p))
    info = solve(cp.Problem(cp.Maximize(scale), cons), solver=solver, solver_options=solver_options)
    if not info.optimal or scale.value is None or float(scale.value) <= 1e-9:
        raise InfeasibleDesignError(
            f"Proposition 4 is infeasible (status {info.status!r}) even with G scaled to 0: no "
            f"state feedback K makes the loop meet alpha = {alpha:g} on this polytope; increase "
            "alpha, shrink the state box, or check that (A_x, B) is stabilisable at every vertex"
        )
    s_opt = float(scale.value)
    K = np.asarray(Y.value) @ np.linalg.inv(np.asarray(Ps.value))
    G_used = G0 * s_opt if s_opt < 1.0 - 1e-6 else G0
    note = f"G_init scaled by {s_opt:.6g} to meet alpha = {alpha:g}; " if s_opt < 1.0 - 1e-6 else ""

    # Observer: Lemma 3 in (R, W = R L) for the rate eps1; smallest ||W|| keeps L moderate.
    R = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((n, p))
    cons = [R >> np.eye(n)]
    cons += [symmetrize(-(he(R @ A - W @ C) + eps1 * R)) >> margin * np.eye(n) for A in s.vertices]
    info_L = solve(
        cp.Problem(cp.Minimize(cp.norm(W, "fro")), cons),
        solver=solver,
        solver_options=solver_options,
    )
    if not info_L.optimal or W.value is None:
        raise InfeasibleDesignError(
            f"Lemma 3 (eq. obsv2) is infeasible at rate eps1 = {eps1:g} (status "
            f"{info_L.status!r}): lower eps1, shrink the state box, or check detectability of "
            "(A_x, C) at every vertex"
        )
    Rv = np.asarray(R.value)
    L = np.linalg.solve(Rv, np.asarray(W.value))
    gains = Gains(K, L, G_used, name="initial")
    beta = detection_gain(
        poly,
        K,
        L,
        G_used,
        margin=margin,
        n_samples=n_samples,
        seed=seed,
        solver=solver,
        solver_options=solver_options,
    )
    Q = beta.matrices.get("Q")
    if not beta.success or Q is None:
        raise InfeasibleDesignError(
            f"Proposition 3 has no certificate for the initial design: {beta.message}"
        )
    Ps_v = np.asarray(Ps.value)
    checks = verify_design(
        s,
        K=K,
        L=L,
        G=G_used,
        beta=beta.value,
        alpha=alpha,
        eps=eps,
        eps1=eps1,
        output=output,
        Q=Q,
        R=Rv,
        margin=margin,
        Ps=Ps_v,
    )
    ok = all_passed(checks)
    return DesignResult(
        method="initial_design",
        gains=gains,
        beta=beta.value,
        alpha=alpha,
        eps1=eps1,
        eps2=eps,
        output=output,
        matrices={"Q": Q, "P_s": Ps_v, "R": Rv},
        verification=checks,
        history=(
            IterationRecord(
                0,
                beta.value,
                G_used,
                info.solve_time + info_L.solve_time,
                info.compile_time + info_L.compile_time,
                worst(checks),
            ),
        ),
        success=ok,
        message=note + ("all original conditions verified" if ok else "independent check FAILED"),
        options=_options(
            alpha=alpha,
            eps=eps,
            eps1=eps1,
            output=output,
            margin=margin,
            solver=solver,
            n_samples=n_samples,
            seed=seed,
            G_init=G0,
        ),
    )


def _options(**kw: Any) -> dict[str, Any]:
    return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in kw.items()}


# ----------------------------------------------------------------- Algorithm 1
def design_watermark_gain(
    poly: JacobianPolytope,
    K: Any,
    L: Any,
    *,
    alpha: float,
    iterations: int = 30,
    beta0: float = 0.01,
    G_init: Any = 1.0,
    eps: float = 1e-3,
    eps1: float | None = None,
    output: str = "paper",
    tol: float = 1e-7,
    prox: float = 1e-4,
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> DesignResult:
    """Algorithm 1: the watermark gain G for fixed K, L (Proposition 5's iterative LMI).

    Each iteration maximises beta subject to Proposition 4 (P_s-form, linear in (P_s, G) for
    a fixed K) and Proposition 5 linearised at the previous (Q0, G0); the previous iterate is
    feasible (ERRATA 7), so beta_i never decreases. ``eps1`` (default: the largest certified
    rate of L, from :func:`wmcasadi.analysis.contraction_rates`) is only reported.

    Raises
    ------
    InfeasibleDesignError
        If the start (G_init, or its largest feasible multiple) certifies less than ``beta0``.
    """
    from .analysis import contraction_rates

    alpha = _check_common(alpha, output)
    s = _Setup(poly, n_samples, seed)
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    K_ = as_matrix("K", K, (m, n))
    L_ = as_matrix("L", L, (n, p))
    G0 = as_matrix("G_init", np.eye(m) * G_init if np.ndim(G_init) == 0 else G_init, (m, m))
    rates = contraction_rates(poly, K=K_, L=L_, n_samples=n_samples, seed=seed, solver=solver)
    if not rates.success or rates.R is None:
        raise InfeasibleDesignError(f"K, L do not satisfy Lemma 3: {rates.message}")
    eps1_v = float(eps1) if eps1 is not None else float(rates.eps1 or 0.0)
    R_obs: FloatArray = rates.R

    Q = cp.Variable((n, n), symmetric=True)
    Gv = cp.Variable((m, m))
    beta = cp.Variable()
    Ps = cp.Variable((n, n), symmetric=True)
    Q0, Q0Q0 = cp.Parameter((n, n), symmetric=True), cp.Parameter((n, n), symmetric=True)
    Bl = B - L_ @ D
    Mw = Bl.T @ Bl + D.T @ D  # Proposition 5's M = (B - LD)'(B - LD) + D'D
    MG0, G0MG0 = cp.Parameter((m, m)), cp.Parameter((m, m), symmetric=True)
    Cb = C - D @ K_
    bound = cp.Parameter(pos=True, value=CERTIFICATE_NORM_BOUND)
    mu = cp.Parameter(nonneg=True, value=margin)  # raised if an iterate fails its check
    cons = [-Q >> mu * np.eye(n), Ps >> mu * np.eye(n)]
    # keep the certificates bounded: the optimum is often approached as ||Q|| grows, which
    # the solver reports as "inaccurate" (a restriction, so every certificate stays sound)
    cons += [-Q << bound * np.eye(n), Ps << bound * np.eye(n)]
    for A in s.vertices:
        Ab = detection_system(A, B, C, D, K_, L_, np.eye(m))[0]
        M11 = Q @ Q0 + Q0 @ Q - Q0Q0 + he(Q @ Ab) + Cb.T @ Cb - mu * np.eye(n)
        M22 = he(Gv.T @ MG0) - G0MG0 - beta * np.eye(m) - mu * np.eye(m)
        prop5 = cp.bmat(
            [
                [M11, Cb.T @ D @ Gv, -Q],
                [(Cb.T @ D @ Gv).T, M22, (Bl @ Gv).T],
                [-Q, Bl @ Gv, np.eye(n)],
            ]
        )
        cons.append(symmetrize(prop5) >> 0)
        Ac = A - B @ K_
        CPs = Cb @ Ps if output == "paper" else C @ Ps
        Dcl = D @ Gv if output == "paper" else np.zeros((p, m))
        cons.append(
            performance_condition_dual(Ac @ Ps, B @ Gv, CPs, Dcl, Ps, alpha, eps)
            >> mu * np.eye(n + m + p)
        )
    G_prev = cp.Parameter((m, m))
    # proximal term: makes each optimum unique (the plain LMI optimum is degenerate and
    # ends "inaccurate"); the previous iterate still scores beta_prev, so beta_i never drops
    objective = beta - prox * (cp.sum_squares(Q - Q0) + cp.sum_squares(Gv - G_prev))
    problem = cp.Problem(cp.Maximize(objective), cons)

    start = _watermark_start(
        s, poly, K_, L_, G0, alpha, eps, output, margin, solver, solver_options, n_samples, seed
    )
    G_cur, Q_cur, Ps_cur, beta_cur, note = start
    bound.value = _norm_bound(Q_cur, Ps_cur)
    if beta_cur < beta0:
        raise InfeasibleDesignError(
            f"the starting point certifies beta = {beta_cur:.3g} < beta0 = {beta0:g}; lower "
            "beta0 or start from another G_init, K, L"
        )

    def check(
        Gx: FloatArray, Qx: FloatArray, Psx: FloatArray, bx: float, mu_used: float = margin
    ) -> dict[str, Any]:
        return verify_design(
            s,
            K=K_,
            L=L_,
            G=Gx,
            beta=bx,
            alpha=alpha,
            eps=eps,
            eps1=eps1_v,
            output=output,
            Q=Qx,
            R=R_obs,
            margin=mu_used,
            Ps=Psx,
        )

    checks = check(G_cur, Q_cur, Ps_cur, beta_cur)
    if not all_passed(checks):
        raise InfeasibleDesignError("the starting point of Algorithm 1 failed its check")
    history = [IterationRecord(0, beta_cur, G_cur, 0.0, 0.0, worst(checks))]
    message = "iteration limit reached"

    def step(state: tuple[Any, ...]) -> tuple[tuple[Any, ...], SolveInfo] | None:
        Gc, Qc = state[0], state[1]
        Q0.value, Q0Q0.value = Qc, symmetrize(Qc @ Qc)
        MG0.value, G0MG0.value = Mw @ Gc, symmetrize(Gc.T @ Mw @ Gc)
        G_prev.value = Gc

        def extract(mu_used: float) -> tuple[Any, ...]:
            Gn, Qn, Psn = np.asarray(Gv.value), np.asarray(Q.value), np.asarray(Ps.value)
            bn = float(np.asarray(beta.value))
            return (Gn, Qn, Psn, bn, check(Gn, Qn, Psn, bn, mu_used), K_, L_)

        return _solve_verified(problem, beta, mu, margin, extract, solver, solver_options)

    state: tuple[Any, ...] = (G_cur, Q_cur, Ps_cur, beta_cur, checks, K_, L_)
    state, history, message = _iterate(
        step, state, history, iterations, tol, progress, "Algorithm 1"
    )
    G_f, Q_f, Ps_f, beta_f, checks_f = state[:5]
    return DesignResult(
        method="design_watermark_gain",
        gains=Gains(K_, L_, G_f, name="algorithm1"),
        beta=beta_f,
        alpha=alpha,
        eps1=eps1_v,
        eps2=eps,
        output=output,
        matrices={"Q": Q_f, "P_s": Ps_f, "R": R_obs},
        verification=checks_f,
        history=tuple(history),
        success=all_passed(checks_f),
        message=note + message,
        options=_options(
            alpha=alpha,
            iterations=iterations,
            beta0=beta0,
            G_init=G0,
            eps=eps,
            output=output,
            tol=tol,
            margin=margin,
            solver=solver,
            n_samples=n_samples,
            seed=seed,
        ),
    )


def _watermark_start(
    s: _Setup,
    poly: JacobianPolytope,
    K: FloatArray,
    L: FloatArray,
    G0: FloatArray,
    alpha: float,
    eps: float,
    output: str,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
    n_samples: int,
    seed: int,
) -> tuple[FloatArray, FloatArray, FloatArray, float, str]:
    """Largest feasible multiple of G0 under Proposition 4, then Q and beta (Proposition 3)."""
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    Ps = cp.Variable((n, n), symmetric=True)
    scale = cp.Variable()
    cons = [Ps >> margin * np.eye(n), scale <= 1.0, scale >= 0.0]
    for A in s.vertices:
        CPs = (C - D @ K) @ Ps if output == "paper" else C @ Ps
        Dcl = D @ G0 * scale if output == "paper" else np.zeros((p, m))
        cons.append(
            performance_condition_dual((A - B @ K) @ Ps, B @ G0 * scale, CPs, Dcl, Ps, alpha, eps)
            >> margin * np.eye(n + m + p)
        )
    info = solve(cp.Problem(cp.Maximize(scale), cons), solver=solver, solver_options=solver_options)
    if not info.optimal or scale.value is None or float(scale.value) <= 1e-9:
        raise InfeasibleDesignError(
            f"Proposition 4 with this K is infeasible (status {info.status!r}) for every G: "
            f"increase alpha (now {alpha:g}) or redesign K"
        )
    sc = float(scale.value)
    G = G0 * sc if sc < 1 - 1e-6 else G0
    note = f"G_init scaled by {sc:.6g} to meet alpha; " if sc < 1 - 1e-6 else ""
    Ps_v = np.asarray(Ps.value)
    if sc < 1 - 1e-6:  # re-solve P_s at the chosen G so it is interior
        Ps_v = _ps_for(s, K, G, alpha, eps, output, margin, solver, solver_options)
    cert = detection_gain(
        poly,
        K,
        L,
        G,
        margin=margin,
        n_samples=n_samples,
        seed=seed,
        solver=solver,
        solver_options=solver_options,
    )
    if not cert.success:
        raise InfeasibleDesignError(
            f"Proposition 3 has no certificate at the start: {cert.message}"
        )
    return G, cert.matrices["Q"], Ps_v, cert.value, note


def _ps_for(
    s: _Setup,
    K: FloatArray,
    G: FloatArray,
    alpha: float,
    eps: float,
    output: str,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> FloatArray:
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    Ps = cp.Variable((n, n), symmetric=True)
    cons = [Ps >> margin * np.eye(n)]
    for A in s.vertices:
        CPs = (C - D @ K) @ Ps if output == "paper" else C @ Ps
        Dcl = D @ G if output == "paper" else np.zeros((p, m))
        cons.append(
            performance_condition_dual((A - B @ K) @ Ps, B @ G, CPs, Dcl, Ps, alpha, eps)
            >> margin * np.eye(n + m + p)
        )
    info = solve(cp.Problem(cp.Minimize(0), cons), solver=solver, solver_options=solver_options)
    if not info.optimal or Ps.value is None:
        raise InfeasibleDesignError(
            f"Proposition 4 became infeasible at the scaled G ({info.status})"
        )
    return np.asarray(Ps.value)


def _solve_verified(
    problem: cp.Problem,
    beta: cp.Variable,
    mu: cp.Parameter,
    margin: float,
    extract: Any,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> tuple[tuple[Any, ...], SolveInfo] | None:
    """Solve one iterate; if its independent check fails (solver residuals of the size of
    the margin on large certificates), re-solve with the margin raised 10x, then 100x."""
    out: tuple[tuple[Any, ...], SolveInfo] | None = None
    for factor in _MARGIN_TRIES:
        mu.value = margin * factor
        info = solve(problem, solver=solver, solver_options=solver_options)
        if not info.optimal or beta.value is None:
            break
        new = extract(margin * factor)
        out = (new, info)
        if all_passed(new[4]):
            break
    mu.value = margin
    return out


def _iterate(
    step: Any,
    state: tuple[Any, ...],
    history: list[IterationRecord],
    iterations: int,
    tol: float,
    progress: bool,
    label: str,
) -> tuple[tuple[Any, ...], list[IterationRecord], str]:
    """Run ``step`` until the iteration limit, a stall, a failure or Ctrl-C.

    States are tuples ``(G, Q, P or P_s, beta, checks, K, L)``; ``step(state)`` returns
    ``(new_state, SolveInfo)`` or None. An iterate is accepted only if its checks pass and
    beta did not decrease.
    """
    if iterations < 0:
        raise InvalidInputError(f"iterations must be >= 0; got {iterations}")
    message = "iteration limit reached"
    bar = tqdm(range(1, iterations + 1), desc=label, disable=not progress, leave=False)
    try:
        for i in bar:
            out = step(state)
            if out is None:
                message = f"stopped at iteration {i}: the convexified LMI was not solved"
                break
            new, info = out
            checks = new[4]
            if not all_passed(checks):
                message = f"stopped at iteration {i}: the iterate failed the independent check"
                break
            beta_prev, beta_new = state[3], new[3]
            if beta_new < beta_prev:
                # the previous iterate is feasible, so a drop is solver inaccuracy: stop there
                message = (
                    f"converged at iteration {i - 1}: the next solve returned a beta "
                    f"{beta_prev - beta_new:.1e} lower (solver accuracy); kept the best"
                )
                break
            state = new
            history.append(
                IterationRecord(
                    i, beta_new, new[0], info.solve_time, info.compile_time, worst(checks)
                )
            )
            bar.set_postfix(beta=f"{beta_new:.5g}")
            if beta_new - beta_prev <= tol * max(1.0, abs(beta_new)):
                message = f"converged at iteration {i} (beta gain below tol = {tol:g})"
                break
    except KeyboardInterrupt:
        message = f"interrupted after {len(history) - 1} iterations; best verified design kept"
    finally:
        bar.close()
    return state, history, message


# ----------------------------------------------------------------- Algorithm 2
def codesign(
    poly: JacobianPolytope,
    *,
    alpha: float,
    iterations: int = 30,
    beta0: float = 0.01,
    G_init: Any = 1.0,
    eps: float = 1e-3,
    eps1: float = 0.5,
    output: str = "paper",
    K_max: float | None = None,
    L_max: float | None = None,
    tol: float = 1e-7,
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    progress: bool = True,
) -> DesignResult:
    """Algorithm 2: co-design of G, K and L maximising beta subject to alpha (and Lemma 3).

    Starts from :func:`initial_design`, then iterates the convex-concave LMIs of
    :mod:`wmcasadi.design_lmis`: Proposition 4 in P-form, Proposition 3 with ``W = Q L``, and
    Lemma 3 (obsv2) with ``R = -Q`` at rate ``eps1``; ctrl2 holds with ``eps2 = eps``. Each
    accepted iterate is verified against the original conditions.

    Parameters
    ----------
    K_max, L_max : float, optional
        Bounds on the Frobenius norms of K and of L (``||L|| <= ||W|| / lambda_min(-Q)``);
        useful with ``output="physical"``, where alpha no longer caps G and a high-gain K can
        buy a large G.
    Other parameters as in :func:`initial_design` and :func:`design_watermark_gain`.
    """
    alpha = _check_common(alpha, output)
    init = initial_design(
        poly,
        alpha=alpha,
        G=G_init,
        eps=eps,
        eps1=eps1,
        output=output,
        margin=margin,
        n_samples=n_samples,
        seed=seed,
        solver=solver,
        solver_options=solver_options,
    )
    s = _Setup(poly, n_samples, seed)
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    K0, L0, G0 = init.K, init.L, init.G
    for name, limit, val in (("K_max", K_max, K0), ("L_max", L_max, L0)):
        if limit is not None and np.linalg.norm(val) > limit:
            raise InfeasibleDesignError(
                f"the initial design has ||{name[0]}||_F = {np.linalg.norm(val):.3g} > {name} = "
                f"{limit:g}; raise {name} or lower eps1/alpha"
            )
    P0 = performance_gain(
        poly,
        K0,
        G0,
        eps=eps,
        output=output,
        margin=margin,
        n_samples=n_samples,
        seed=seed,
        solver=solver,
    )
    if not P0.success or P0.value > alpha:
        raise InfeasibleDesignError(f"Proposition 4 (P-form) failed at the start: {P0.message}")
    Q0, L0, beta_start, eps1_used = _codesign_start(s, K0, G0, eps1, margin, solver, solver_options)
    if beta_start < beta0:
        raise InfeasibleDesignError(
            f"the initial design certifies beta = {beta_start:.3g} < beta0 = {beta0:g}"
            + (zero_dynamics_hint(poly) or "; lower beta0 or change alpha")
        )

    P = cp.Variable((n, n), symmetric=True)
    Q = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((n, p))
    K = cp.Variable((m, n))
    Gv = cp.Variable((m, m))
    beta = cp.Variable()
    Y = cp.hstack([-K, Gv])
    split4, split3 = SplitParams.new(), SplitParams.new()
    lin_T4, lin_S3 = Linearisation(m, n + m), Linearisation(m, n + m)
    lin_N3 = PlainLinearisation(p, n + m)
    q_min = cp.Parameter(pos=True, value=1.0)
    bound = cp.Parameter(pos=True, value=CERTIFICATE_NORM_BOUND)
    mu = cp.Parameter(nonneg=True, value=margin)  # raised if an iterate fails its check
    cons = [P >> mu * np.eye(n), -Q >> mu * np.eye(n)]
    cons += [P << bound * np.eye(n), -Q << bound * np.eye(n)]  # see design_watermark_gain
    for A in s.vertices:
        cons.append(performance_ccp(A, B, C, D, P, Y, alpha, eps, mu, split4, lin_T4, output) >> 0)
        cons.append(detection_ccp(A, B, C, D, Q, W, Y, beta, mu, split3, lin_S3, lin_N3) >> 0)
        cons.append(observer_rate_lmi(A, C, Q, W, eps1_used, mu) >> 0)
    if K_max is not None:
        cons.append(cp.norm(K, "fro") <= K_max)
    if L_max is not None:
        cons += [-Q >> q_min * np.eye(n), cp.norm(W, "fro") <= L_max * q_min]
    problem = cp.Problem(cp.Maximize(beta), cons)
    C0 = np.hstack([C, np.zeros((p, m))])

    def check(
        Kx: FloatArray,
        Lx: FloatArray,
        Gx: FloatArray,
        Px: FloatArray,
        Qx: FloatArray,
        bx: float,
        mu_used: float = margin,
    ) -> dict[str, Any]:
        return verify_design(
            s,
            K=Kx,
            L=Lx,
            G=Gx,
            beta=bx,
            alpha=alpha,
            eps=eps,
            eps1=eps1_used,
            output=output,
            Q=Qx,
            R=-Qx,
            margin=mu_used,
            P=Px,
        )

    P0m = P0.matrices["P"]
    bound.value = _norm_bound(P0m, Q0)
    checks = check(K0, L0, G0, P0m, Q0, beta_start)
    if not all_passed(checks):
        raise InfeasibleDesignError("the starting point of Algorithm 2 failed its check")
    history = [IterationRecord(0, beta_start, G0, 0.0, 0.0, worst(checks))]

    def step(state: tuple[Any, ...]) -> tuple[tuple[Any, ...], SolveInfo] | None:
        Gc, Qc, Pc, _, _, Kc, Lc = state
        Y0 = np.hstack([-Kc, Gc])
        X4 = np.hstack([B.T @ Pc, np.zeros((m, m))])
        t4 = balance(X4, Y0)
        split4.set(t4)
        lin_T4.set(X4, Y0, t4, -1.0)
        X3 = np.hstack([(Qc @ B - Qc @ Lc @ D).T, np.zeros((m, m))])
        t3 = balance(X3, Y0)
        split3.set(t3)
        lin_S3.set(X3, Y0, t3, +1.0)
        lin_N3.set(C0 + D @ Y0)
        q_min.value = float(np.linalg.eigvalsh(-Qc)[0])

        def extract(mu_used: float) -> tuple[Any, ...]:
            Qn = np.asarray(Q.value)
            Kn, Gn, Pn = np.asarray(K.value), np.asarray(Gv.value), np.asarray(P.value)
            Ln = np.linalg.solve(Qn, np.asarray(W.value))
            bn = float(np.asarray(beta.value))
            return (Gn, Qn, Pn, bn, check(Kn, Ln, Gn, Pn, Qn, bn, mu_used), Kn, Ln)

        return _solve_verified(problem, beta, mu, margin, extract, solver, solver_options)

    state: tuple[Any, ...] = (G0, Q0, P0m, beta_start, checks, K0, L0)
    state, history, message = _iterate(
        step, state, history, iterations, tol, progress, "Algorithm 2"
    )
    G_f, Q_f, P_f, beta_f, checks_f, K_f, L_f = state
    return DesignResult(
        method="codesign",
        gains=Gains(K_f, L_f, G_f, name="codesign"),
        beta=beta_f,
        alpha=alpha,
        eps1=eps1_used,
        eps2=eps,
        output=output,
        matrices={"Q": Q_f, "P": P_f, "R": -Q_f},
        verification=checks_f,
        history=tuple(history),
        success=all_passed(checks_f),
        message=message,
        options=_options(
            alpha=alpha,
            iterations=iterations,
            beta0=beta0,
            G_init=init.G,
            eps=eps,
            eps1=eps1_used,
            output=output,
            K_max=K_max,
            L_max=L_max,
            tol=tol,
            margin=margin,
            solver=solver,
            n_samples=n_samples,
            seed=seed,
        ),
    )


def _norm_bound(*mats: FloatArray) -> float:
    """Bound on the certificate norms: the default, or 10x the start's if that is larger."""
    return max(CERTIFICATE_NORM_BOUND, 10.0 * max(float(np.linalg.norm(M, 2)) for M in mats))


def _codesign_start(
    s: _Setup,
    K: FloatArray,
    G: FloatArray,
    eps1: float,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> tuple[FloatArray, FloatArray, float, float]:
    """Start of Algorithm 2 for the fixed K, G of the initial design: (Q, L, beta, eps1).

    With ``W = Q L`` both Proposition 3 and Lemma 3 with ``R = -Q`` are linear in (Q, W), so
    the observer gain is re-chosen here jointly with Q (largest beta). eps1 is halved (at most
    6 times) when the rate cannot be met with ``R = -Q``.
    """
    n, m, p = _vars_P_s(s)
    B, C, D = s.plant.B, s.plant.C, s.plant.D
    Q = cp.Variable((n, n), symmetric=True)
    W = cp.Variable((n, p))
    beta = cp.Variable()
    rate = cp.Parameter(nonneg=True)
    Cb = C - D @ K
    Z = Q @ B - W @ D  # Q (B - L D)
    cons = [-Q >> margin * np.eye(n), -Q << CERTIFICATE_NORM_BOUND * np.eye(n)]
    for A in s.vertices:
        E11 = he(Q @ A - W @ C) - he(Z @ K) + Cb.T @ Cb
        E12 = Z @ G + Cb.T @ D @ G
        E3 = bmat([[E11, E12], [E12.T, G.T @ D.T @ D @ G - beta * np.eye(m)]])
        cons.append(symmetrize(E3) >> margin * np.eye(n + m))  # Proposition 3
        cons.append(observer_rate_lmi(A, C, Q, W, rate, margin) >> 0)  # Lemma 3, R = -Q
    problem = cp.Problem(cp.Maximize(beta), cons)
    e = eps1
    for _ in range(7):
        rate.value = e
        info = solve(problem, solver=solver, solver_options=solver_options)
        if info.optimal and Q.value is not None and beta.value is not None:
            Qv = np.asarray(Q.value)
            return Qv, np.linalg.solve(Qv, np.asarray(W.value)), float(beta.value), e
        e /= 2
    raise InfeasibleDesignError(
        "no Q < 0 and L satisfy Proposition 3 together with Lemma 3 (R = -Q) for the initial K, "
        f"G, even at rate {e:.3g}: the detection certificate needs the zero dynamics "
        "A_x - B D^-1 C to be contracting on the polytope (docs/codesign.md); shrink the box, "
        "lower eps1 or change the output"
    )
