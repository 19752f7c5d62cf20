"""One run's layout and functions of the CVODES loop, and the stacked right-hand side of B
runs with its Jacobian as loops over the runs, for C.

CVODES integrates B runs as one state (:mod:`._loop`).  On the virtual machine the stacked
right-hand side is one SX Function with B copies of a run's expression.  Compiled to C the
same way, its code grows with B (114 kB at B = 64, 6-40 s of compilation), and as an
external Function without derivative information CasADi takes its Jacobian as dense: the
integrator's work vector then grows as (B n_int)^2 (1.5 million doubles at B = 64, 5.6 at
B = 128), although functional iteration never evaluates it.  Here the C code is the
single-run function called in a loop (``Function.map``: about 7 kB whatever B), and the
library also holds ``jac_loop_dae``, the exact Jacobian: block diagonal, one run's
``d ode / d (x, p)`` per block, evaluated by the same kind of loop.  CasADi reads the
Jacobian's sparsity from it (work vector 80,000 doubles at B = 64) and BDF's Newton
iteration evaluates it.  Every run's operations are those of the SX copy on the VM, in the
same order, so the numbers are the same bit for bit (tests/test_cvodes_tuning.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from ..gains import Gains
from ..model.plant import Plant
from ..signals.watermarks import Watermark

__all__ = ["Layout", "stacked_dae"]

_INS = ("t", "x", "z", "p", "u")
_OUTS = ("ode", "alg", "quad", "zero")


@dataclass(frozen=True)
class Layout:
    """Sizes and slices of the per-run state, parameter and output vectors."""

    n: int
    m: int
    p: int
    n_theta: int

    @property
    def n_s(self) -> int:
        """Per-run state chained across steps (x, xhat)."""
        return 2 * self.n

    @property
    def n_int(self) -> int:
        """Per-run state integrated within a step (x, xhat, theta, e)."""
        return 2 * self.n + self.n_theta + 1

    @property
    def n_q(self) -> int:
        """Per-step parameters (omega, nu, xi_sample, du, replace, replaying, y_replayed,
        theta_k)."""
        return self.n + 2 * self.p + 2 * self.m + 2 + self.n_theta

    @property
    def n_out(self) -> int:
        """Per-step outputs (y_sent, y_rec, u, xi, r, u_plant)."""
        return 3 * self.p + 3 * self.m

    def q_slices(self) -> dict[str, slice]:
        """Slices of the parameter vector q."""
        n, m, p = self.n, self.m, self.p
        edges = {
            "omega": n,
            "nu": p,
            "xi": m,
            "du": m,
            "replace": 1,
            "replaying": 1,
            "y_par": p,
            "theta": self.n_theta,
        }
        return _slices(edges)

    def out_slices(self) -> dict[str, slice]:
        """Slices of the output vector."""
        m, p = self.m, self.p
        return _slices({"y_sent": p, "y_rec": p, "u": m, "xi": m, "r": p, "u_plant": m})


def _slices(sizes: dict[str, int]) -> dict[str, slice]:
    out, i = {}, 0
    for name, size in sizes.items():
        out[name] = slice(i, i + size)
        i += size
    return out


def stacked_dae(ode1: ca.Function, batch_size: int) -> tuple[ca.Function, ca.Function]:
    """``(loop_dae, jac_loop_dae)`` of ``batch_size`` runs of ``ode1`` ``(xe, p) -> ode``.

    ``loop_dae`` is ``(t, x, z, p, u) -> (ode, alg, quad, zero)`` on the stacked vectors
    (run-major blocks), as ``integrator`` takes it; ``jac_loop_dae`` has the signature of
    ``loop_dae.jacobian()`` (CasADi's naming, which it looks for in a compiled library),
    with the block-diagonal ``jac_ode_x`` and ``jac_ode_p`` and empty other blocks.
    """
    B = int(batch_size)
    n_x, n_p = ode1.nnz_in(0), ode1.nnz_in(1)
    xe, po = ca.SX.sym("xe", n_x), ca.SX.sym("po", n_p)
    f1 = ode1(xe, po)
    jx, jp = ca.jacobian(f1, xe), ca.jacobian(f1, po)
    # the nonzeros of one run's blocks; a block-diagonal matrix with equal blocks stores
    # them run after run (column-major), so the mapped columns are its nonzeros
    jac1 = ca.Function("loop_rhs_jac", [xe, po], [jx.nz[:], jp.nz[:]])
    X, P = ca.MX.sym("x", n_x * B), ca.MX.sym("p", n_p * B)
    Xr, Pr = ca.reshape(X, n_x, B), ca.reshape(P, n_p, B)
    ode = ca.vec(ode1.map(B)(Xr, Pr))
    nzx, nzp = jac1.map(B)(Xr, Pr)
    blocks = {
        ("ode", "x"): ca.MX(_diag(jx.sparsity(), B), ca.vec(nzx)),
        ("ode", "p"): ca.MX(_diag(jp.sparsity(), B), ca.vec(nzp)),
    }
    t, none = ca.MX.sym("t"), ca.MX(0, 1)
    ins = [t, X, none, P, none]
    dae = ca.Function("loop_dae", ins, [ode, none, none, none], list(_INS), list(_OUTS))
    outs = [ode, none, none, none]
    res, names = [], []
    for o, out in zip(_OUTS, outs, strict=True):
        for i, arg in zip(_INS, ins, strict=True):
            res.append(blocks.get((o, i), ca.MX(out.numel(), arg.numel())))
            names.append(f"jac_{o}_{i}")
    seeds = [ca.MX.sym(f"out_{o}", out.sparsity()) for o, out in zip(_OUTS, outs, strict=True)]
    jac_names = list(_INS) + [f"out_{o}" for o in _OUTS]
    jac = ca.Function("jac_loop_dae", ins + seeds, res, jac_names, names)
    return dae, jac


def _diag(sp: ca.Sparsity, B: int) -> ca.Sparsity:
    """``B`` copies of ``sp`` on the diagonal."""
    return ca.diagcat(*[ca.DM(sp, 1.0)] * B).sparsity()


def _single_run_functions(
    plant: Plant, gains: Gains, watermark: Watermark, lay: Layout, dt: float
) -> tuple[ca.Function, ca.Function]:
    """Sample-time outputs and ODE right-hand side of one run, as SX Functions."""
    n, m, p = lay.n, lay.m, lay.p
    K, L, G = ca.DM(gains.K), ca.DM(gains.L), ca.DM(gains.G)
    B_, C_, D_ = ca.DM(plant.B), ca.DM(plant.C), ca.DM(plant.D)
    f = plant.f_function

    s = ca.SX.sym("s", lay.n_s)
    x, xhat = s[:n], s[n : 2 * n]
    q = ca.SX.sym("q", lay.n_q)
    qs = lay.q_slices()
    theta = q[qs["theta"]]
    xi = ca.reshape(watermark.output(theta, q[qs["xi"]]), m, 1)
    u = -ca.mtimes(K, xhat) + ca.mtimes(G, xi)
    rho = q[qs["replace"]]
    u_plant = (1 - rho) * u + q[qs["du"]]
    y_sent = ca.mtimes(C_, x) + ca.mtimes(D_, u_plant) + q[qs["nu"]]
    # if_else selects the recorded sample exactly (no arithmetic on it) while replaying.
    y_rec = ca.if_else(q[qs["replaying"]] > 0.5, q[qs["y_par"]], y_sent)
    r = y_rec - ca.mtimes(C_, xhat) - ca.mtimes(D_, u)
    out1 = ca.Function(
        "sample_outputs",
        [s, q],
        [ca.vertcat(y_sent, y_rec, u, xi, r, u_plant)],
        ["s", "q"],
        ["out"],
    )

    xe = ca.SX.sym("xe", lay.n_int)
    x, xhat, theta = xe[:n], xe[n : 2 * n], xe[2 * n : lay.n_int - 1]
    po = ca.SX.sym("po", n + p + 2 * m + 1)
    omega, y_rec_c = po[:n], po[n : n + p]
    xi_sample, du, rho = po[n + p : n + p + m], po[n + p + m : n + p + 2 * m], po[-1]
    xi = ca.reshape(watermark.output(theta, xi_sample), m, 1)
    u = -ca.mtimes(K, xhat) + ca.mtimes(G, xi)
    u_plant = (1 - rho) * u + du
    r = y_rec_c - ca.mtimes(C_, xhat) - ca.mtimes(D_, u)
    dx = f(x) + ca.mtimes(B_, u_plant) + omega
    dxhat = f(xhat) + ca.mtimes(B_, u) + ca.mtimes(L, r)
    dtheta = ca.reshape(watermark.rhs(theta), lay.n_theta, 1)
    ode1 = ca.Function(
        "loop_rhs",
        [xe, po],
        [ca.vertcat(dx, dxhat, dtheta, ca.sumsqr(r) / dt)],
        ["xe", "p"],
        ["ode"],
    )
    return out1, ode1
