"""Certified analysis LMIs on a Jacobian polytope (paper Lemmas 1-3, Propositions 3-4).

Every function solves with cvxpy (Clarabel by default) at the polytope vertices and returns
a frozen certificate only after the independent check of :func:`wmcasadi.lmi.verify`:
eigenvalues at every vertex and at the exact Jacobian of sampled states of the box. A
status other than ``optimal`` or a failed check gives ``success=False`` and ``value=nan``
(or raises :class:`~wmcasadi.CertificateError` with ``raise_on_failure=True``).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import cvxpy as cp
import numpy as np

from ._validation import FloatArray, as_matrix, check_positive
from .certificates import GainCertificate, RateCertificate
from .conditions import (
    detection_system,
    lower_gain_condition,
    performance_system,
    rate_condition,
    upper_gain_condition,
)
from .exceptions import CertificateError
from .lmi import DEFAULT_MARGIN, VERIFY_FRACTION, SolveInfo, solve, verify

if TYPE_CHECKING:
    from .polytope import JacobianPolytope

__all__ = [
    "upper_incremental_gain",
    "lower_incremental_gain",
    "detection_gain",
    "performance_gain",
    "contraction_rates",
]

_MARGIN_TRIES = (1.0, 10.0, 100.0)  # re-solve with a larger margin if the check fails
#: When the optimum is approached only as ||P|| or ||Q|| grows without bound the solver ends
#: "inaccurate"; the problem is then re-solved with ||X|| <= this bound (a restriction, so
#: the certificate stays sound).
CERTIFICATE_NORM_BOUND = 1e4


class _Setup:
    """Vertices and sampled exact Jacobians of a polytope, mapped to a closed loop."""

    def __init__(self, poly: JacobianPolytope, n_samples: int, seed: int) -> None:
        self.poly = poly
        self.plant = poly.plant
        X = poly.sample_states(int(n_samples), np.random.default_rng(seed))
        self.vertices = np.array(poly.vertices)
        self.samples = self.plant.jacobians(X)
        self.n_samples = int(n_samples)
        self.seed = seed

    def plant_matrices(self, B: Any, C: Any, D: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
        n = self.plant.n_states
        B_ = as_matrix("B", self.plant.B if B is None else B, (n, None))
        C_ = as_matrix("C", self.plant.C if C is None else C, (None, n))
        D_ = as_matrix("D", self.plant.D if D is None else D, (C_.shape[0], B_.shape[1]))
        return B_, C_, D_


def _spectral_abscissa(As: FloatArray) -> FloatArray:
    return np.array([np.linalg.eigvals(A).real.max() for A in As])


def zero_dynamics_abscissa(
    V: FloatArray, B: FloatArray, C: FloatArray, D: FloatArray
) -> FloatArray | None:
    """Max real part of the eigenvalues of ``A_v - B D^-1 C`` per vertex (None unless D is
    square and invertible): the lower-gain certificate with Q < 0 needs them negative."""
    if D.shape[0] != D.shape[1] or np.linalg.matrix_rank(D) < D.shape[0]:
        return None
    return _spectral_abscissa(V - B @ np.linalg.solve(D, C))


def zero_dynamics_hint(poly: JacobianPolytope) -> str:
    """A sentence on the plant's zero dynamics for error messages ('' if they are Hurwitz)."""
    p = poly.plant
    zd = zero_dynamics_abscissa(np.array(poly.vertices), p.B, p.C, p.D)
    if zd is None or zd.max() < -1e-9:
        return ""
    return (
        f"; the zero dynamics A_x - B D^-1 C are not Hurwitz at vertex {int(np.argmax(zd))} "
        f"(max Re eig {zd.max():.3g}), so no K, L, G certifies beta > 0 "
        "(docs/certificates.md, Sec. 5): change the output or shrink the box"
    )


def _finish(cert: GainCertificate, raise_on_failure: bool) -> GainCertificate:
    if raise_on_failure and not cert.success:
        raise CertificateError(cert.message)
    return cert


def _optimise_gain(
    kind: str,
    sense: str,
    vertices: FloatArray,
    samples: FloatArray,
    B: FloatArray,
    C: FloatArray,
    D: FloatArray,
    *,
    eps: float,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
    options: dict[str, Any],
    diagnostics: dict[str, Any],
    n_samples: int,
) -> GainCertificate:
    """Minimise gamma in Lemma 1 (``sense="upper"``) or maximise it in Lemma 2 (``"lower"``)."""
    n = vertices.shape[1]
    X = cp.Variable((n, n), symmetric=True)
    gamma = cp.Variable()
    I_all = np.eye(n + B.shape[1])

    def conds(A: Any, Xv: Any, g: Any) -> list[Any]:
        if sense == "upper":
            return [upper_gain_condition(A, B, C, D, Xv, g, eps)]
        return [lower_gain_condition(A, B, C, D, Xv, g)]

    sign = 1.0 if sense == "upper" else -1.0  # X = P > 0 or X = Q < 0
    last: tuple[SolveInfo, Any] | None = None
    for factor in _MARGIN_TRIES:
        mu = margin * factor
        cons = [conds(A, X, gamma)[0] >> mu * I_all for A in vertices]
        cons.append(sign * X >> mu * np.eye(n))
        objective = cp.Minimize(gamma) if sense == "upper" else cp.Maximize(gamma)
        info = solve(cp.Problem(objective, cons), solver=solver, solver_options=solver_options)
        if info.status == cp.OPTIMAL_INACCURATE:
            bounded = [*cons, sign * X << CERTIFICATE_NORM_BOUND * np.eye(n)]
            info = solve(
                cp.Problem(objective, bounded), solver=solver, solver_options=solver_options
            )
            diagnostics["norm_bound"] = CERTIFICATE_NORM_BOUND
        if not info.optimal or X.value is None or gamma.value is None:
            last = (info, None)
            break  # a larger margin will not cure infeasibility or a solver failure
        Xv, gv = np.array(X.value), float(gamma.value)
        check = verify(
            functools.partial(conds, Xv=Xv, g=gv),
            vertices,
            samples,
            margin=VERIFY_FRACTION * mu,
            constants={"P" if sense == "upper" else "-Q": sign * Xv},
            names=("Lemma 1" if sense == "upper" else "Lemma 2",),
        )
        last = (info, (Xv, gv, check, mu))
        if check.passed:
            break
    assert last is not None
    info, sol = last
    opts = {**options, "margin": margin, "solver": solver, "n_samples": n_samples}
    name = "P" if sense == "upper" else "Q"
    if sol is None:
        hint = _failure_hint(kind, info, diagnostics)
        return GainCertificate(
            kind, math.nan, False, hint, solve=info, diagnostics=diagnostics, options=opts
        )
    Xv, gv, check, mu = sol
    opts["margin"] = mu
    if not check.passed:
        msg = (
            f"solver returned {info.status} but the independent check failed "
            f"({check.describe()}); the value is not certified"
        )
        return GainCertificate(
            kind, math.nan, False, msg, {name: Xv}, info, check, diagnostics, opts
        )
    return GainCertificate(
        kind,
        gv,
        True,
        _success_message(kind, gv, diagnostics),
        {name: Xv},
        info,
        check,
        diagnostics,
        opts,
    )


def _failure_hint(kind: str, info: SolveInfo, diag: dict[str, Any]) -> str:
    msg = f"no certificate: solver status {info.status!r} {info.message}".rstrip()
    unstable = diag.get("unstable_vertices", [])
    if unstable and kind in ("upper", "performance"):
        msg += (
            f"; the (closed-loop) Jacobian is not Hurwitz at vertex {unstable[0]} "
            f"(max Re eig {diag['spectral_abscissa'][unstable[0]]:.3g}), so no finite "
            "upper gain can be certified: stabilise the loop or shrink the state box"
        )
    elif kind in ("lower", "detection"):
        zd = diag.get("zero_dynamics_abscissa")
        if zd is not None and zd.max() >= -1e-9:
            msg += (
                f"; the zero dynamics A_x - B D^-1 C are not Hurwitz at vertex "
                f"{int(np.argmax(zd))} (max Re eig {zd.max():.3g}), which Q < 0 requires "
                "whatever K, L, G are (docs/certificates.md, Sec. 5)"
            )
        else:
            msg += "; try a smaller state box or a different K, L (Q < 0 is required)"
    return msg


def _success_message(kind: str, value: float, diag: dict[str, Any]) -> str:
    msg = f"certified {kind} gain {value:.6g}"
    zd = diag.get("zero_dynamics_abscissa")
    if kind in ("lower", "detection") and value <= 1e-6:
        msg += "; no positive lower gain is certified"
        if zd is not None and zd.max() >= -1e-9:
            msg += (
                f": the zero dynamics A_x - B D^-1 C are not Hurwitz at vertex "
                f"{int(np.argmax(zd))} (max Re eig {zd.max():.3g}; docs/certificates.md, "
                "Sec. 5)"
            )
    bound = diag.get("feedthrough_bound")
    if kind in ("lower", "detection") and bound is not None:
        if value >= bound - 1e-4 * max(1.0, abs(bound)):
            msg += f"; pinned at the feedthrough bound lambda_min(D'D) = {bound:.6g}" + (
                " (of G'D'DG): K and L do not change this certificate"
                if kind == "detection"
                else ""
            )
    if kind == "performance" and bound is not None and value <= bound + 1e-4 * max(1.0, bound):
        msg += f"; equal to the feedthrough floor lambda_max(G'D'DG) = {bound:.6g}"
    return msg


def _remark2(kind: str, Dbar: FloatArray, options: dict[str, Any]) -> GainCertificate:
    return GainCertificate(
        kind,
        0.0,
        True,
        "Remark 2: the feedthrough is rank deficient (lambda_min(D'D) = 0), so the incremental "
        "lower gain is 0: give the output a direct channel from the input (relative degree 0)",
        diagnostics={"feedthrough_bound": 0.0},
        options=options,
    )


def upper_incremental_gain(
    poly: JacobianPolytope,
    B: Any = None,
    C: Any = None,
    D: Any = None,
    *,
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    raise_on_failure: bool = False,
) -> GainCertificate:
    """Lemma 1: smallest certified incremental upper gain gamma+ of x' = f(x) + B u, y = C x + D u.

    Parameters
    ----------
    poly : JacobianPolytope
        Polytope of A_x over the state box.
    B, C, D : array_like, optional
        Default to the plant's matrices.
    margin : float
        Strictness margin requested from the solver (the check accepts ``margin / 10``).
    n_samples, seed : int
        Sampled states for the exact-Jacobian check.
    solver, solver_options
        cvxpy solver name and options.
    raise_on_failure : bool
        Raise :class:`~wmcasadi.CertificateError` instead of returning ``success=False``.

    Returns
    -------
    GainCertificate
        ``value`` is gamma+ on energies; ``l2_gain`` its square root (ERRATA 5).
    """
    s = _Setup(poly, n_samples, seed)
    B_, C_, D_ = s.plant_matrices(B, C, D)
    return _finish(
        _gain_on(
            s,
            "upper",
            "upper",
            s.vertices,
            s.samples,
            B_,
            C_,
            D_,
            0.0,
            margin,
            solver,
            solver_options,
            {},
        ),
        raise_on_failure,
    )


def lower_incremental_gain(
    poly: JacobianPolytope,
    B: Any = None,
    C: Any = None,
    D: Any = None,
    *,
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    raise_on_failure: bool = False,
) -> GainCertificate:
    """Lemma 2: the largest certified incremental lower gain gamma- (with Q < 0).

    The same LMI without the sign constraint on Q (the plain KYP value, which may be larger
    but certifies nothing, since the storage -x'Qx must be positive) is reported as
    ``diagnostics["sign_free_value"]``. Parameters as in :func:`upper_incremental_gain`.
    """
    s = _Setup(poly, n_samples, seed)
    B_, C_, D_ = s.plant_matrices(B, C, D)
    cert = _gain_on(
        s,
        "lower",
        "lower",
        s.vertices,
        s.samples,
        B_,
        C_,
        D_,
        0.0,
        margin,
        solver,
        solver_options,
        {},
    )
    if cert.solve is not None:
        cert.diagnostics["sign_free_value"] = _sign_free_lower(
            s.vertices, B_, C_, D_, solver, solver_options
        )
    return _finish(cert, raise_on_failure)


def detection_gain(
    poly: JacobianPolytope,
    K: Any,
    L: Any,
    G: Any,
    *,
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    raise_on_failure: bool = False,
) -> GainCertificate:
    """Proposition 3: the largest certified beta (detection index) of the observer under replay.

    Lemma 2 on eq. observer_with_water (:func:`wmcasadi.conditions.detection_system`),
    maximum beta with Q < 0. ``beta <= lambda_min(G'D'DG)`` always (the (2,2) block); when
    the optimum sits there the message says so.
    """
    s = _Setup(poly, n_samples, seed)
    B, C, D = s.plant_matrices(None, None, None)
    K_, L_, G_ = _gains(s, K, L, G)
    V = detection_system(s.vertices, B, C, D, K_, L_, G_)[0]
    S = detection_system(s.samples, B, C, D, K_, L_, G_)[0]
    _, Bb, Cb, Db = detection_system(s.vertices[0], B, C, D, K_, L_, G_)
    cert = _gain_on(
        s,
        "detection",
        "lower",
        V,
        S,
        Bb,
        Cb,
        Db,
        0.0,
        margin,
        solver,
        solver_options,
        {"K": K_, "L": L_, "G": G_},
    )
    return _finish(cert, raise_on_failure)


def performance_gain(
    poly: JacobianPolytope,
    K: Any,
    G: Any,
    *,
    eps: float = 1e-3,
    output: str = "paper",
    margin: float = DEFAULT_MARGIN,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    raise_on_failure: bool = False,
) -> GainCertificate:
    """Proposition 4: the smallest certified alpha (performance loss) of the watermarked loop.

    Parameters
    ----------
    eps : float
        The ``eps P`` term of Proposition 4 (> 0; it also certifies eq. ctrl2 with eps2 = eps).
    output : {"paper", "physical"}
        Performance output: the paper's ``y' = (C - D K) x' + D G xi`` (ERRATA 2; then
        ``alpha >= lambda_max(G'D'DG)``) or the physical plant output ``C x'``.
    """
    s = _Setup(poly, n_samples, seed)
    B, C, D = s.plant_matrices(None, None, None)
    check_positive("eps", eps)
    K_, _, G_ = _gains(s, K, None, G)
    V = performance_system(s.vertices, B, C, D, K_, G_, output=output)[0]
    S = performance_system(s.samples, B, C, D, K_, G_, output=output)[0]
    _, Bb, Cb, Db = performance_system(s.vertices[0], B, C, D, K_, G_, output=output)
    cert = _gain_on(
        s,
        "performance",
        "upper",
        V,
        S,
        Bb,
        Cb,
        Db,
        eps,
        margin,
        solver,
        solver_options,
        {"K": K_, "G": G_, "eps": eps, "output": output},
    )
    return _finish(cert, raise_on_failure)


def _gains(s: _Setup, K: Any, L: Any, G: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
    n, m, p = s.plant.n_states, s.plant.n_inputs, s.plant.n_outputs
    K_ = as_matrix("K", K, (m, n))
    L_ = as_matrix("L", L, (n, p)) if L is not None else np.zeros((n, p))
    G_ = as_matrix("G", G, (m, m))
    return K_, L_, G_


def _gain_on(
    s: _Setup,
    kind: str,
    sense: str,
    V: FloatArray,
    S: FloatArray,
    B: FloatArray,
    C: FloatArray,
    D: FloatArray,
    eps: float,
    margin: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
    inputs: dict[str, Any],
) -> GainCertificate:
    check_positive("margin", margin)
    alpha_v = _spectral_abscissa(V)
    DtD = D.T @ D
    diag: dict[str, Any] = {
        "spectral_abscissa": alpha_v,
        "unstable_vertices": [int(i) for i in np.flatnonzero(alpha_v >= 0)],
        "feedthrough_bound": float(np.linalg.eigvalsh(DtD)[0 if sense == "lower" else -1])
        if DtD.size
        else 0.0,
        "n_vertices": int(len(V)),
    }
    options = {**inputs, "seed": s.seed}
    if sense == "lower" and diag["feedthrough_bound"] <= 1e-12:
        return _remark2(kind, D, options)
    if sense == "lower" and D.shape[0] == D.shape[1]:
        # with D square and invertible, Q < 0 needs the zero dynamics A - B D^-1 C to be
        # contracting (docs/certificates.md, Sec. 5); for Prop. 3 they do not depend on K, L, G
        diag["zero_dynamics_abscissa"] = zero_dynamics_abscissa(V, B, C, D)
    return _optimise_gain(
        kind,
        sense,
        V,
        S,
        B,
        C,
        D,
        eps=eps,
        margin=margin,
        solver=solver,
        solver_options=solver_options,
        options=options,
        diagnostics=diag,
        n_samples=s.n_samples,
    )


def _sign_free_lower(
    V: FloatArray,
    B: FloatArray,
    C: FloatArray,
    D: FloatArray,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> float | None:
    """Lemma 2's LMI with Q of any sign: a diagnostic, never a certificate."""
    n = V.shape[1]
    Q = cp.Variable((n, n), symmetric=True)
    g = cp.Variable()
    cons = [lower_gain_condition(A, B, C, D, Q, g) >> 0 for A in V]
    info = solve(cp.Problem(cp.Maximize(g), cons), solver=solver, solver_options=solver_options)
    return float(g.value) if info.optimal and g.value is not None else None


# --------------------------------------------------------------------- Lemma 3
def contraction_rates(
    poly: JacobianPolytope,
    *,
    K: Any = None,
    L: Any = None,
    margin: float = DEFAULT_MARGIN,
    rtol: float = 1e-3,
    n_samples: int = 1000,
    seed: int = 0,
    solver: str = "CLARABEL",
    solver_options: Mapping[str, Any] | None = None,
    raise_on_failure: bool = False,
) -> RateCertificate:
    """Lemma 3: the largest certified rates eps1 (eq. obsv2, needs L) and eps2 (eq. ctrl2, needs K).

    Each rate is found by bisection on a DPP-compiled LMI feasibility problem
    ``-(A_cl^T R + R A_cl + eps R) >= margin I`` at every vertex with ``R >= I`` (the
    condition is homogeneous in R). The bisection starts below the necessary bound
    ``-2 max_v max Re eig(A_cl,v)`` and stops at relative width ``rtol``.
    """
    if K is None and L is None:
        raise ValueError("contraction_rates needs K (for eps2), L (for eps1) or both")
    s = _Setup(poly, n_samples, seed)
    B, C, _ = s.plant_matrices(None, None, None)
    n, m, p = s.plant.n_states, s.plant.n_inputs, s.plant.n_outputs
    results: dict[str, tuple[float, float, FloatArray | None, Any, int, str]] = {}
    if L is not None:
        L_ = as_matrix("L", L, (n, p))
        results["observer"] = _max_rate(
            s.vertices - L_ @ C, s.samples - L_ @ C, False, margin, rtol, solver, solver_options
        )
    if K is not None:
        K_ = as_matrix("K", K, (m, n))
        results["controller"] = _max_rate(
            s.vertices - B @ K_, s.samples - B @ K_, True, margin, rtol, solver, solver_options
        )
    ok = all(
        math.isfinite(r[0]) and r[0] > 0 and r[3] is not None and r[3].passed
        for r in results.values()
    )
    msgs = [f"{k}: {r[5]}" for k, r in results.items()]
    obs, ctl = results.get("observer"), results.get("controller")
    cert = RateCertificate(
        eps1=None if obs is None else obs[0],
        eps2=None if ctl is None else ctl[0],
        eps1_upper=None if obs is None else obs[1],
        eps2_upper=None if ctl is None else ctl[1],
        R=None if obs is None else obs[2],
        S=None if ctl is None else ctl[2],
        success=ok,
        message="; ".join(msgs),
        verification={k: r[3] for k, r in results.items() if r[3] is not None},
        solves=sum(r[4] for r in results.values()),
        options={
            "margin": margin,
            "rtol": rtol,
            "solver": solver,
            "seed": seed,
            "n_samples": n_samples,
        },
    )
    if raise_on_failure and not ok:
        raise CertificateError(cert.message)
    return cert


def _max_rate(
    V: FloatArray,
    S: FloatArray,
    dual: bool,
    margin: float,
    rtol: float,
    solver: str,
    solver_options: Mapping[str, Any] | None,
) -> tuple[float, float, FloatArray | None, Any, int, str]:
    """Bisection for the largest eps with a verified rate certificate; returns
    (eps, upper bound, X, verification, solves, message)."""
    abscissa = _spectral_abscissa(V)
    upper = float(-2.0 * abscissa.max())
    if upper <= 0:
        worst = int(np.argmax(abscissa))
        return (
            math.nan,
            upper,
            None,
            None,
            0,
            f"the closed loop is not Hurwitz at vertex {worst} (max Re eig "
            f"{abscissa[worst]:.3g}): no rate > 0 exists; change the gain or the box",
        )
    n = V.shape[1]
    X = cp.Variable((n, n), symmetric=True)
    eps = cp.Parameter(nonneg=True)
    cons = [rate_condition(A, X, eps, dual=dual) >> margin * np.eye(n) for A in V]
    prob = cp.Problem(cp.Minimize(0), [*cons, X >> np.eye(n)])

    def attempt(e: float) -> tuple[FloatArray, Any] | None:
        eps.value = e
        info = solve(prob, solver=solver, solver_options=solver_options)
        if not info.optimal or X.value is None:
            return None
        Xv = np.array(X.value)
        chk = verify(
            _rate_check(Xv, e, dual),
            V,
            S,
            margin=VERIFY_FRACTION * margin,
            constants={"S" if dual else "R": Xv},
            names=("Lemma 3",),
        )
        return (Xv, chk) if chk.passed else None

    lo, hi, solves = 0.0, upper, 0
    best = attempt(lo)
    solves += 1
    if best is None:
        return (
            math.nan,
            upper,
            None,
            None,
            solves,
            "no verified certificate even at rate 0 (try a smaller box)",
        )
    while hi - lo > rtol * max(hi, 1e-12):
        mid = 0.5 * (lo + hi)
        res = attempt(mid)
        solves += 1
        if res is None:
            hi = mid
        else:
            lo, best = mid, res
    return (lo, upper, best[0], best[1], solves, f"certified rate {lo:.6g}")


def _rate_check(Xv: FloatArray, e: float, dual: bool) -> Callable[[FloatArray], Sequence[Any]]:
    return lambda A: [rate_condition(A, Xv, e, dual=dual)]
