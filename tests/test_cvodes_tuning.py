"""What was changed on the CVODES path for speed keeps the numbers: the JIT-compiled
right-hand side, the buffer calls, the trace-free summaries, and the compiled fixed-step
anchors of the watermark generator (shared with the fast path), checked against CVODES."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

import casadi as ca
import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.paper.setups import robot_scenario
from wmcasadi.signals._generator import GENERATOR_STEP
from wmcasadi.signals.chaotic import ROSSLER_ATTRACTOR_POINT
from wmcasadi.simulation import _cache, _loop
from wmcasadi.simulation._run import _Inputs
from wmcasadi.simulation._stacked import stacked_dae
from wmcasadi.simulation.simulate import summarise_batch


def _robot(watermark: str, t_final: float = 20.0) -> wm.Scenario:
    return robot_scenario(
        paper_gains("paper-opt"),
        watermark=watermark,
        threshold=0.01,
        t_final=t_final,
        attack_start=0.7 * t_final,
    )


@pytest.fixture
def fresh_loops(monkeypatch):
    monkeypatch.setattr(_cache, "_loops", OrderedDict())


def test_jit_compiled_rhs_gives_the_same_numbers_bit_for_bit(monkeypatch, fresh_loops):
    sc = _robot("chaotic")
    vm = wm.simulate_batch(sc, [1, 2], batch_size=2)
    loop = sc.compiled(2)
    assert loop.backend == "vm"  # 2 x 2000 run-steps: below the JIT threshold
    # switch on the first chunk of a new loop: a run half on the VM, half compiled
    monkeypatch.setattr(_cache, "_loops", OrderedDict())
    monkeypatch.setattr(_loop, "JIT_AFTER_RUN_STEPS", 1000)
    mixed = wm.simulate_batch(sc, [1, 2], batch_size=2)
    loop = sc.compiled(2)
    assert loop.backend == "c", loop.backend_note
    for a, b in zip(vm, mixed, strict=True):
        np.testing.assert_array_equal(a.g, b.g)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.theta, b.theta)


def test_bdf_on_the_compiled_rhs_and_jacobian_gives_the_same_numbers(monkeypatch, fresh_loops):
    # Newton iterations evaluate the compiled Jacobian (Adams' functional iteration does not)
    sc = dataclasses.replace(_robot("bernoulli", t_final=5.0), method="bdf")
    vm = wm.simulate_batch(sc, [1, 2], batch_size=2)
    assert sc.compiled(2).backend == "vm"
    monkeypatch.setattr(_cache, "_loops", OrderedDict())
    monkeypatch.setattr(_loop, "JIT_AFTER_RUN_STEPS", 200)
    wm.simulate_batch(sc, [1, 2], batch_size=2)  # compiles after the first chunk
    loop = sc.compiled(2)
    assert loop.backend == "c", loop.backend_note
    compiled = wm.simulate_batch(sc, [1, 2], batch_size=2)
    for a, b in zip(vm, compiled, strict=True):
        np.testing.assert_array_equal(a.g, b.g)
        np.testing.assert_array_equal(a.x, b.x)


def test_buffer_call_equals_the_dm_call(fresh_loops):
    sc = _robot("bernoulli")
    loop = sc.compiled(3)
    inputs = _Inputs(sc, [4, 5, 6], loop.layout, None)
    Q = inputs.block(0, 50).q()  # (B, L, n_q)
    S = np.tile(np.r_[sc.x0, sc.xhat0], (3, 1)) + 0.01
    after, out = loop.advance(S, Q)
    # the same mapaccum through DM: stacked (B rows, L) column-major inputs and outputs
    traj_dm, out_dm = loop.run(50)(S.reshape(-1), Q.transpose(0, 2, 1).reshape(-1, 50))
    np.testing.assert_array_equal(after, np.asarray(traj_dm).reshape(3, -1, 50).transpose(0, 2, 1))
    np.testing.assert_array_equal(out, np.asarray(out_dm).reshape(3, -1, 50).transpose(0, 2, 1))


def test_summaries_are_the_results_without_traces():
    sc = _robot("chaotic")
    full = wm.simulate_batch(sc, [3, 8], batch_size=2)
    lean = summarise_batch(sc, [3, 8], batch_size=2)
    for a, b in zip(full, lean, strict=True):
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.g, b.g)
        for name in ("first_alarm", "detection_delay", "false_alarm", "watermark_power"):
            assert getattr(a, name) == getattr(b, name)
        assert a.max_g(14.0, 20.0) == b.max_g(14.0, 20.0)


def _cvodes_orbit(wm_: wm.ChaoticWatermark, theta0: np.ndarray, n: int, dt: float) -> np.ndarray:
    th = ca.SX.sym("th", wm_.n_states)
    integ = ca.integrator(
        "ref", "cvodes", {"x": th, "ode": wm_.rhs(th)}, 0.0, list(np.arange(1, n) * dt),
        {"abstol": 1e-13, "reltol": 1e-13, "max_num_steps": 10**6},
    )  # fmt: skip
    return np.hstack([theta0[:, None], np.asarray(integ(x0=theta0)["xf"])])


def test_anchors_follow_a_tight_cvodes_orbit_and_continue_exactly():
    w = wm.ChaoticWatermark.rossler_prototype4().with_theta0(ROSSLER_ATTRACTOR_POINT)
    anchors = w.states(3001, 0.01)
    ref = _cvodes_orbit(w, np.asarray(ROSSLER_ATTRACTOR_POINT), 3001, 0.01)
    err = np.abs(anchors - ref).max(axis=0)
    assert err[1000] <= 1e-8 and err[-1] <= 1e-6  # 10 s and 30 s of a chaotic orbit
    # a fixed-step map: a longer horizon and a blockwise draw continue it bit for bit
    np.testing.assert_array_equal(w.states(6001, 0.01)[:, :3001], anchors)
    take = w.anchor_sampler(3001, 0.01)
    np.testing.assert_array_equal(np.hstack([take(7), take(1500), take(1494)]), anchors)
    assert GENERATOR_STEP == 0.01  # one RK4 step per sample at the paper's dt


def test_random_starts_are_deterministic_distinct_and_on_the_attractor():
    w = wm.ChaoticWatermark.rossler_prototype4()
    starts = np.stack([w.start(np.random.default_rng(s)) for s in range(40)])
    again = np.stack([w.start(np.random.default_rng(s)) for s in range(40)])
    np.testing.assert_array_equal(starts, again)
    assert len({tuple(v) for v in starts}) == 40
    # on the attractor: the burned-in points lie within the range of a long orbit
    orbit = w.with_theta0(ROSSLER_ATTRACTOR_POINT).states(20001, 0.01)
    lo, hi = orbit.min(axis=1), orbit.max(axis=1)
    span = hi - lo
    assert np.all(starts >= lo - 0.05 * span) and np.all(starts <= hi + 0.05 * span)


def test_default_cvodes_settings_are_the_measured_choice():
    sc = _robot("bernoulli")
    opts = _loop.solver_settings(sc.rtol, sc.atol, sc.method, sc.solver_options).cvodes_options()
    assert (sc.method, sc.rtol, sc.atol) == ("adams", 1e-6, 1e-8)
    assert opts["nonlinear_solver_iteration"] == "functional"
    assert opts["max_num_steps"] == 10000
    tight = wm.simulate(dataclasses.replace(sc, rtol=1e-11, atol=1e-13), seed=0)
    res = wm.simulate(sc, seed=0)
    assert np.abs(res.g - tight.g).max() <= 1e-6 * tight.g.max()


@pytest.mark.parametrize("watermark", ["chaotic", "bernoulli"])
def test_stacked_rhs_and_jacobian_equal_casadi_ad_of_the_stacked_expression(watermark):
    # the compiled loop's functions: one run's function mapped over the runs, and the
    # block-diagonal Jacobian assembled from one run's; the oracle is CasADi's own AD of the
    # stacked SX expression that the VM integrates
    sc, B = _robot(watermark), 5
    loop = _loop.CompiledLoop(sc.plant, sc.gains, sc.watermark, sc.dt, _loop.solver_settings(
        sc.rtol, sc.atol, sc.method, None), B)  # fmt: skip
    X, P, ode = loop._dae["x"], loop._dae["p"], loop._dae["ode"]
    ref = ca.Function("ref", [X, P], [ode, ca.jacobian(ode, X), ca.jacobian(ode, P)])
    dae, jac = stacked_dae(loop._ode1, B)
    rng = np.random.default_rng(3)
    x, p = rng.normal(size=X.numel()), rng.normal(size=P.numel())
    f, jx, jp = ref(x, p)
    np.testing.assert_array_equal(np.asarray(dae(0.2, x, [], p, [])[0]), np.asarray(f))
    out = jac(t=0.2, x=x, p=p, z=[], u=[])
    for name, want in (("jac_ode_x", jx), ("jac_ode_p", jp)):
        assert out[name].sparsity() == want.sparsity(), name
        np.testing.assert_array_equal(np.asarray(out[name].nonzeros()), want.nonzeros())
    assert all(out[k].nnz() == 0 for k in jac.name_out() if k not in ("jac_ode_x", "jac_ode_p"))


def test_compiled_loop_memory_grows_linearly_with_the_batch(fresh_loops):
    # with a dense Jacobian (an external Function without one) CVODES' work grew as B^2:
    # 1.5 million doubles at B = 64; with the exact block-diagonal one it is linear
    sc = _robot("bernoulli")
    sizes = {}
    for B in (8, 64):
        loop = sc.compiled(B)
        loop._compile()
        assert loop.backend == "c", loop.backend_note
        sizes[B] = loop.integrator.sz_w()
    assert sizes[64] <= 8 * sizes[8] * 1.1
    assert sizes[64] < 40_000
