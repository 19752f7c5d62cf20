"""The gain LMIs of Lemmas 1 and 2 on a stack of (closed-loop) Jacobians, solved and checked.

:func:`gain_on` diagnoses the degenerate cases (zero output, Remark 2, zero dynamics), then
solves Lemma 1 (``sense="upper"``) or Lemma 2 (``"lower"``) at the vertices and checks the
certificate independently at the vertices and the sampled Jacobians
(:func:`~wmcasadi.certify.verification.verify`). Used by :mod:`.incremental`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from ._polydata import (
    CERTIFICATE_NORM_BOUND,
    PolytopeData,
    spectral_abscissa,
    zero_dynamics_abscissa,
    zero_dynamics_note,
)
from ._vertex_lmi import vertex_psd
from .certificates import GainCertificate
from .conditions import lower_gain_condition, upper_gain_condition
from .lmi import failure_reason, is_infeasible, solve, with_margin_retries
from .verification import VERIFY_FRACTION, SolveInfo, Verification, verify

__all__ = ["gain_on", "sign_free_lower"]


def gain_on(
    s: PolytopeData,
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
    """The certified gain of ``(A, B, C, D)`` for ``A`` over the vertices ``V`` (checked also
    at the sampled Jacobians ``S``): ``kind`` names it, ``sense`` picks Lemma 1 or 2."""
    alpha_v = spectral_abscissa(V)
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
    scale2 = float(np.linalg.norm(np.hstack([C, D]), 2)) ** 2
    if scale2 == 0.0:  # the output is identically zero
        return GainCertificate(
            kind,
            0.0,
            True,
            "C = 0 and D = 0: the output is zero, so is the gain",
            diagnostics=diag,
            options=options,
        )
    if sense == "lower" and diag["feedthrough_bound"] <= 1e-12 * scale2:
        return _remark2(kind, D, diag["feedthrough_bound"], options)
    if sense == "lower" and D.shape[0] == D.shape[1]:
        # with D square and invertible, Q < 0 needs the zero dynamics A - B D^-1 C to be
        # contracting (docs/certificates.md, Sec. 5); for Prop. 3 they do not depend on K, L, G
        diag["zero_dynamics_abscissa"] = zero_dynamics_abscissa(V, B, C, D)
    lmi = _GainLMI(sense, V, S, B, C, D, eps, solver, solver_options, diag)
    info, sol = with_margin_retries(margin, lmi.attempt)
    opts = {
        **options,
        "margin": margin,
        "solver": solver,
        "n_samples": s.n_samples,
        "output_scale": float(np.sqrt(lmi.s2)),
    }
    return _certificate(kind, sense, info, sol, opts, diag)


@dataclass(frozen=True)
class _Solution:
    X: FloatArray  # P (Lemma 1) or Q (Lemma 2), in the original output units
    gamma: float
    check: Verification
    mu: float  # the margin it was solved with


class _GainLMI:
    """Lemma 1 (minimise gamma, ``X = P > 0``) or Lemma 2 (maximise gamma, ``X = Q < 0``).

    For a small output, ``||[C, D]||_2 = s < 1``, the LMI is solved for ``(C, D) / s``: gamma
    and the certificate scale exactly with ``s^2``, so the absolute margin cannot dominate a
    small gain. The check is made on the original ``(C, D)`` with the margin scaled by
    ``s^2``. Larger outputs are solved as they are (the margin is then relatively smaller).
    """

    def __init__(
        self,
        sense: str,
        V: FloatArray,
        S: FloatArray,
        B: FloatArray,
        C: FloatArray,
        D: FloatArray,
        eps: float,
        solver: str,
        solver_options: Mapping[str, Any] | None,
        diagnostics: dict[str, Any],
    ) -> None:
        self.sense, self.V, self.S, self.B, self.C, self.D, self.eps = sense, V, S, B, C, D, eps
        self.solver, self.solver_options, self.diagnostics = solver, solver_options, diagnostics
        self.s2 = min(float(np.linalg.norm(np.hstack([C, D]), 2)) ** 2, 1.0)
        self.n = V.shape[1]
        self.X = cp.Variable((self.n, self.n), symmetric=True)
        self.gamma = cp.Variable()
        self.sign = 1.0 if sense == "upper" else -1.0  # X = P > 0 or X = Q < 0

    def condition(self, A: Any, X: Any, g: Any, C: Any, D: Any) -> Any:
        if self.sense == "upper":
            return upper_gain_condition(A, self.B, C, D, X, g, self.eps)
        return lower_gain_condition(A, self.B, C, D, X, g)

    def attempt(self, mu: float) -> tuple[tuple[SolveInfo, _Solution | None], bool]:
        """Solve with margin ``mu`` and check; done if solved and passed, or not solved."""
        n, X, sign = self.n, self.X, self.sign
        Cn, Dn = self.C / np.sqrt(self.s2), self.D / np.sqrt(self.s2)
        I_all = np.eye(n + self.B.shape[1])
        cons = vertex_psd(lambda A: self.condition(A, X, self.gamma, Cn, Dn), self.V, mu * I_all)
        cons.append(sign * X >> mu * np.eye(n))
        objective = cp.Maximize(self.gamma) if self.sense == "lower" else cp.Minimize(self.gamma)
        info = solve(
            cp.Problem(objective, cons), solver=self.solver, solver_options=self.solver_options
        )
        if info.status == cp.OPTIMAL_INACCURATE:
            bounded = [*cons, sign * X << CERTIFICATE_NORM_BOUND * np.eye(n)]
            info = solve(
                cp.Problem(objective, bounded),
                solver=self.solver,
                solver_options=self.solver_options,
            )
            self.diagnostics["norm_bound"] = CERTIFICATE_NORM_BOUND
        if not info.optimal or X.value is None or self.gamma.value is None:
            return (info, None), True
        Xv, gv = self.s2 * np.array(X.value), self.s2 * float(self.gamma.value)
        check = verify(
            lambda A: [self.condition(A, Xv, gv, self.C, self.D)],
            self.V,
            self.S,
            margin=VERIFY_FRACTION * mu * self.s2,
            constants={"P" if self.sense == "upper" else "-Q": sign * Xv},
            names=("Lemma 1" if self.sense == "upper" else "Lemma 2",),
        )
        return (info, _Solution(Xv, gv, check, mu)), check.passed


def _certificate(
    kind: str,
    sense: str,
    info: SolveInfo,
    sol: _Solution | None,
    opts: dict[str, Any],
    diag: dict[str, Any],
) -> GainCertificate:
    """The certificate of the last attempt: not solved, solved but failed, or certified."""
    if sol is None:
        hint = _failure_hint(kind, info, diag)
        return GainCertificate(
            kind, math.nan, False, hint, solve=info, diagnostics=diag, options=opts
        )
    name = "P" if sense == "upper" else "Q"
    opts["margin"] = sol.mu
    if not sol.check.passed:
        msg = (
            f"solver returned {info.status} but the independent check failed "
            f"({sol.check.describe()}); the value is not certified"
        )
        return GainCertificate(
            kind, math.nan, False, msg, {name: sol.X}, info, sol.check, diag, opts
        )
    # a negative lower bound says nothing more than 0 does
    gv = max(sol.gamma, 0.0) if sense == "lower" else sol.gamma
    msg = _success_message(kind, gv, diag)
    return GainCertificate(kind, gv, True, msg, {name: sol.X}, info, sol.check, diag, opts)


def _failure_hint(kind: str, info: SolveInfo, diag: dict[str, Any]) -> str:
    # the structural diagnoses below make every status expected, so they are always given
    msg = f"no certificate: the LMI is {failure_reason(info)}"
    unstable = diag.get("unstable_vertices", [])
    if not unstable and kind in ("upper", "performance") and is_infeasible(info):
        msg += (
            "; every vertex is Hurwitz, but no common quadratic storage P exists on this box: "
            "add damping or feedback, or shrink the state box"
        )
    if unstable and kind in ("upper", "performance"):
        msg += (
            f"; the (closed-loop) Jacobian is not Hurwitz at vertex {unstable[0]} "
            f"(max Re eig {diag['spectral_abscissa'][unstable[0]]:.3g}), so no finite "
            "upper gain can be certified: stabilise the loop or shrink the state box"
        )
    elif kind in ("lower", "detection"):
        note = zero_dynamics_note(diag.get("zero_dynamics_abscissa"))
        if note:
            msg += (
                f"; {note}, which Q < 0 requires whatever K, L, G are (docs/certificates.md, "
                "Sec. 5)"
            )
        elif is_infeasible(info):
            msg += "; try a smaller state box" + (
                " or a different L (Q < 0 is required)" if kind == "detection" else ""
            )
    return msg


def _success_message(kind: str, value: float, diag: dict[str, Any]) -> str:
    msg = f"certified {kind} gain {value:.6g}"
    bound = diag.get("feedthrough_bound")
    if kind in ("lower", "detection") and value <= 1e-6 * max(bound or 0.0, 1e-300):
        msg += "; no positive lower gain is certified"
        note = zero_dynamics_note(diag.get("zero_dynamics_abscissa"))
        if note:
            msg += f": {note} (docs/certificates.md, Sec. 5)"
    if kind in ("lower", "detection") and bound and abs(value - bound) <= 1e-4 * bound:
        which = "lambda_min(G'D'DG)" if kind == "detection" else "lambda_min(D'D)"
        msg += f"; pinned at the feedthrough bound {which} = {bound:.6g}" + (
            ": K and L cannot raise this certificate" if kind == "detection" else ""
        )
    if kind in ("upper", "performance") and bound and abs(value - bound) <= 1e-4 * bound:
        which = "lambda_max(G'D'DG)" if kind == "performance" else "lambda_max(D'D)"
        msg += f"; equal to the feedthrough floor {which} = {bound:.6g}"
    return msg


def _remark2(kind: str, Dbar: FloatArray, bound: float, options: dict[str, Any]) -> GainCertificate:
    if kind == "detection":
        G = options["G"]
        why = (
            f"the feedthrough D G is rank deficient (lambda_min(G'D'DG) = {bound:.3g})"
            + (" because G is singular" if np.linalg.matrix_rank(G) < G.shape[0] else "")
            + ", so beta = 0: use an invertible G and an output with a direct channel"
        )
    else:
        why = (
            f"the feedthrough is rank deficient (lambda_min(D'D) = {bound:.3g}), so the "
            "incremental lower gain is 0: give the output a direct channel from the input "
            "(relative degree 0)"
        )
    return GainCertificate(
        kind,
        0.0,
        True,
        "Remark 2: " + why,
        diagnostics={"feedthrough_bound": bound},
        options=options,
    )


def sign_free_lower(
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
    cons = vertex_psd(lambda A: lower_gain_condition(A, B, C, D, Q, g), V)
    info = solve(cp.Problem(cp.Maximize(g), cons), solver=solver, solver_options=solver_options)
    return float(g.value) if info.optimal and g.value is not None else None
