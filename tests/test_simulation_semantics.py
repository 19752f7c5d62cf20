"""What the simulated loop means, each point pinned by at least two independent tests.

* the detector window sigma and the normalisation of g (eq. detector, docs/simulation.md);
* the observer runs on the controller's u, not on the attacked plant input;
* the replay lag: the observer receives the transmitted sample k - lag/dt, bit for bit;
* the alignment at the attack start: sample S is the first replayed one, the input offset
  acts from t_S on, and the sample sent at t_S belongs to the recording.

Many tests use a loop at rest: a linear plant with x0 = xhat0 = 0, no process noise, no
watermark and L = 0. Then x, xhat and u stay exactly 0 and the sensor sends y_k = nu_k, the
measurement noise that the test chose, so the expected values come from the test's own data.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.paper.setups import make_watermark

A2 = np.array([[0.0, 1.0], [-2.0, -0.4]])
B2, C2, D2 = np.array([[0.0], [1.0]]), np.array([[1.0, 0.3]]), np.array([[0.5]])


def _rest_scenario(nu, *, dt, t_final, attack=None, window=0.5, K=((0.7, 0.2),)):
    plant = wm.plants.linear_plant(A2, B2, C2, D2)
    N1 = round(t_final / dt) + 1
    nu = np.asarray(nu, dtype=float).reshape(1, -1)[:, :N1]
    return wm.Scenario(
        plant,
        wm.Gains(K=np.array(K), L=np.zeros((2, 1)), G=[[1.0]]),
        t_final=t_final,
        dt=dt,
        attack=attack or wm.NoAttack(),
        detector=wm.ResidualEnergyDetector(window=window),
        noise=wm.NoiseSequence(np.zeros((2, N1)), nu),
        rtol=1e-10,
        atol=1e-12,
    )


def _pendulum() -> wm.Plant:
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(x[1], -ca.sin(x[0]) - 0.5 * x[1])
    return wm.Plant(x, f, [[0], [1]], [[1, 0.5]], [[0.4]], name="pendulum")


# ------------------------------------------------------------- window and normalisation
def test_constant_residual_gives_a_ramp_then_r_squared():
    r0, dt, sigma, t_final = 0.3, 0.05, 0.5, 1.5
    res = wm.simulate(_rest_scenario(np.full(31, r0), dt=dt, t_final=t_final, window=sigma))
    np.testing.assert_array_equal(res.residual[0], r0)  # the loop is at rest
    t = res.t
    # E(t) = r0^2 t; g = r0^2 t / sigma while the window reaches before 0, then r0^2
    np.testing.assert_allclose(res.energy, r0**2 * t, rtol=1e-9, atol=1e-15)
    expected = r0**2 * np.minimum(t, sigma) / sigma
    np.testing.assert_allclose(res.g, expected, rtol=1e-9, atol=1e-15)
    w = round(sigma / dt)
    assert res.g[w - 1] < r0**2 * (1 - 0.5 / w) and res.g[w] == pytest.approx(r0**2)


@pytest.mark.parametrize("sigma", [0.3, 0.75])
def test_g_is_the_windowed_integral_of_the_residual(sigma):
    """A piecewise-constant residual: g from a numpy sum of the simulated residual."""
    dt, t_final = 0.05, 2.0
    nu = np.random.default_rng(4).uniform(-1, 1, 41)
    res = wm.simulate(_rest_scenario(nu, dt=dt, t_final=t_final, window=sigma))
    r = res.residual[0]
    np.testing.assert_array_equal(r, nu)  # r_k = y_k - C xhat - D u = nu_k at rest
    w = round(sigma / dt)
    inc = r[:-1] ** 2 * dt  # the residual is held over [t_k, t_k+1)
    g = np.array([inc[max(k - w, 0) : k].sum() / sigma for k in range(r.size)])
    np.testing.assert_allclose(res.g, g, rtol=1e-9, atol=1e-14)
    # off by one step either way would differ by a whole sample's energy
    shorter = np.array([inc[max(k - w + 1, 0) : k].sum() / sigma for k in range(r.size)])
    assert np.abs(res.g - shorter).max() > 1e-3


def test_g_is_the_energy_difference_over_the_window_on_a_moving_loop():
    """A nonlinear loop whose residual varies inside the steps: g_k = (E_k - E_{k-w}) / sigma."""
    plant = _pendulum()
    sc = wm.Scenario(
        plant,
        wm.Gains([[1.0, 0.8]], [[1.5], [0.6]], [[1.2]]),
        t_final=3.0,
        dt=0.02,
        watermark=wm.BernoulliWatermark(period=0.1),
        attack=wm.ReplayAttack(2.0, lag=1.5),
        detector=wm.ResidualEnergyDetector(window=0.4),
        noise=wm.UniformNoise(0.05, 0.05),
        x0=[0.3, 0.0],
        xhat0=[0.0, 0.0],
    )
    res = wm.simulate(sc, seed=3)
    w = round(0.4 / 0.02)
    E = res.energy
    delayed = np.concatenate([np.zeros(w), E[:-w]])
    np.testing.assert_allclose(res.g, (E - delayed) / 0.4, rtol=1e-12, atol=1e-15)
    assert np.all(np.diff(E) > 0) and res.g[w:].min() > 0


# --------------------------------------------------- the observer runs on the controller's u
def _attacked_linear(input_offset=0.0, replace_input=False):
    plant = wm.plants.linear_plant(A2, B2, C2, D2)
    return wm.Scenario(
        plant,
        wm.Gains([[1.0, 0.5]], [[1.2], [0.8]], [[0.7]]),
        t_final=3.0,
        dt=0.02,
        watermark=wm.BernoulliWatermark(period=0.1),
        attack=wm.ReplayAttack(1.6, input_offset=input_offset, replace_input=replace_input),
        detector=wm.ResidualEnergyDetector(window=0.4),
        noise=wm.UniformNoise(0.05, 0.05),
        x0=[0.5, -0.2],
        xhat0=[0.0, 0.0],
        rtol=1e-11,
        atol=1e-13,
    )


def test_the_observer_does_not_see_the_attack_input():
    """Under replay the observer gets the recording and u = -K xhat + G xi: its trajectory
    cannot depend on what the attacker adds to (or puts in place of) the plant input."""
    runs = [
        wm.simulate(_attacked_linear(), seed=2),
        wm.simulate(_attacked_linear(0.7), seed=2),
        wm.simulate(_attacked_linear(lambda t: np.sin(5 * t)[None, :]), seed=2),
        wm.simulate(_attacked_linear(-0.4, replace_input=True), seed=2),
    ]
    S = round(1.6 / 0.02)
    for other in runs[1:]:
        np.testing.assert_allclose(other.xhat, runs[0].xhat, rtol=0, atol=1e-9)
        np.testing.assert_allclose(other.u, runs[0].u, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(other.y_received, runs[0].y_received)
        assert np.abs(other.x[:, S + 5 :] - runs[0].x[:, S + 5 :]).max() > 1e-2  # x does


def _step_maps(M, dt):
    """Phi = e^{M dt} and Gamma = int_0^dt e^{M s} ds, from one block exponential."""
    n = M.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n], big[:n, n:] = M, np.eye(n)
    E = scipy.linalg.expm(big * dt)
    return E[:n, :n], E[:n, n:]


@pytest.mark.parametrize("replace_input", [False, True])
def test_observer_matches_the_paper_equation_with_the_controller_input(replace_input):
    """xhat' = A xhat + B u + L (y_rec - C xhat - D u), u = -K xhat + G xi (paper eqs.
    observer and controller), stepped exactly with the matrix exponential; the same
    equation fed u_plant = u + du (the attacked input) is far from the simulation."""
    sc = _attacked_linear(0.7, replace_input=replace_input)
    res = wm.simulate(sc, seed=2)
    K, L, G = sc.gains.K, sc.gains.L, sc.gains.G
    dt = sc.dt
    Abar = A2 - B2 @ K - L @ (C2 - D2 @ K)
    Phi, Gam = _step_maps(Abar, dt)
    xh, wrong = np.zeros(2), np.zeros(2)
    ref, ref_wrong = [xh], [wrong]
    for k in range(res.t.size - 1):
        xi, y = res.xi[:, k], res.y_received[:, k]
        du = res.u_plant[:, k] - res.u[:, k]  # what the attacker changes (0 before S)
        xh = Phi @ xh + Gam @ ((B2 - L @ D2) @ G @ xi + L @ y)
        # the same observer on the plant's input: B and D L see du too
        wrong = Phi @ wrong + Gam @ ((B2 - L @ D2) @ (G @ xi + du) + L @ y)
        ref.append(xh)
        ref_wrong.append(wrong)
    ref, ref_wrong = np.array(ref).T, np.array(ref_wrong).T
    np.testing.assert_allclose(res.xhat, ref, rtol=0, atol=1e-9)
    assert np.abs(res.xhat - ref_wrong).max() > 1e-2


# ---------------------------------------------------------------- replay lag and offset
@pytest.mark.parametrize(
    "start, lag, t_final",
    [(1.0, None, 1.5), (1.0, 0.6, 1.5), (1.0, 0.5, 1.5), (0.8, 0.8, 1.6)],
    ids=["lag=start", "lag<start", "lag=t_final-start", "replay to 2T"],
)
def test_replayed_samples_are_the_sent_ones_shifted_by_the_lag(start, lag, t_final):
    dt = 0.05
    N1 = round(t_final / dt) + 1
    marker = 1.0 + np.arange(N1) / 1000.0  # every transmitted sample is different
    res = wm.simulate(
        _rest_scenario(marker, dt=dt, t_final=t_final, attack=wm.ReplayAttack(start, lag=lag))
    )
    S = round(start / dt)
    lag_steps = round((start if lag is None else lag) / dt)
    np.testing.assert_array_equal(res.y_sent[0], marker)  # the loop is at rest
    expected = np.concatenate([marker[:S], marker[np.arange(S, N1) - lag_steps]])
    np.testing.assert_array_equal(res.y_received[0], expected)
    np.testing.assert_array_equal(res.residual[0], expected)  # and this is what g sees
    # the alignment at the start: the last live sample is S - 1, the first replayed is S
    assert res.y_received[0, S - 1] == marker[S - 1]
    assert res.y_received[0, S] == marker[S - lag_steps] != marker[S]


def test_replay_equals_the_attack_free_run_shifted_by_the_lag():
    """A moving nonlinear loop: during the attack the observer receives, bit for bit, what
    the sensor sent lag/dt steps earlier in the same run without attack (same seed)."""
    plant = _pendulum()
    common = dict(
        t_final=3.0,
        dt=0.02,
        watermark=wm.BernoulliWatermark(period=0.1),
        noise=wm.UniformNoise(0.05, 0.05),
        x0=[0.3, 0.0],
    )
    gains = wm.Gains([[1.0, 0.8]], [[1.5], [0.6]], [[1.2]])
    healthy = wm.simulate(wm.Scenario(plant, gains, **common), seed=9)
    for start, lag in [(2.0, 1.1), (1.5, 1.5)]:
        attacked = wm.simulate(
            wm.Scenario(plant, gains, attack=wm.ReplayAttack(start, lag=lag), **common), seed=9
        )
        S, lg = round(start / 0.02), round(lag / 0.02)
        k = np.arange(S, healthy.t.size)
        np.testing.assert_array_equal(attacked.y_received[:, k], healthy.y_sent[:, k - lg])
        np.testing.assert_array_equal(attacked.y_sent[:, :S], healthy.y_sent[:, :S])
        assert np.abs(attacked.y_received[:, S:] - healthy.y_sent[:, S:]).max() > 1e-2


def test_the_sample_sent_at_the_start_is_the_last_replayed_one():
    """With lag = t_final - start the replay ends on the sample sent at t = start."""
    dt, start, t_final = 0.05, 1.0, 1.5
    marker = 1.0 + np.arange(31) / 1000.0
    sc = _rest_scenario(
        marker, dt=dt, t_final=t_final, attack=wm.ReplayAttack(start, lag=t_final - start)
    )
    res = wm.simulate(sc)
    S, N = round(start / dt), round(t_final / dt)
    assert res.y_received[0, N] == res.y_sent[0, S] == marker[S]
    # a shorter lag would replay samples sent after the start: refused
    with pytest.raises(wm.InvalidInputError, match="shorter than the replay duration"):
        _rest_scenario(marker, dt=dt, t_final=t_final, attack=wm.ReplayAttack(start, lag=0.45))


def test_the_input_offset_acts_from_the_start_sample_on():
    """x' = A x + B du from t_S: x_S = 0 and x_{k+1} = Phi x_k + Gamma B du_k afterwards."""
    dt, start, t_final = 0.05, 1.0, 1.5
    offset = lambda t: (0.5 + t)[None, :]  # noqa: E731 - a callable offset of t
    sc = _rest_scenario(
        np.zeros(31),
        dt=dt,
        t_final=t_final,
        attack=wm.ReplayAttack(start, input_offset=offset),
        K=((0.0, 0.0),),
    )
    res = wm.simulate(sc)
    S = round(start / dt)
    du = res.u_plant[0] - res.u[0]
    np.testing.assert_array_equal(du[:S], 0.0)
    np.testing.assert_allclose(du[S:], 0.5 + res.t[S:], rtol=1e-15)
    np.testing.assert_array_equal(res.x[:, : S + 1], 0.0)  # nothing acted before t_S
    Phi, Gam = _step_maps(A2, dt)
    xk, ref = np.zeros(2), [np.zeros(2)] * (S + 1)
    for k in range(S, res.t.size - 1):
        xk = Phi @ xk + Gam @ B2[:, 0] * (0.5 + res.t[k])
        ref.append(xk)
    np.testing.assert_allclose(res.x, np.array(ref).T, rtol=0, atol=1e-10)
    assert np.abs(res.x[:, S + 1]).max() > 1e-3
    np.testing.assert_array_equal(res.xhat, 0.0)  # the observer never sees it (L = 0)


def test_the_start_sample_survives_later_blocks_of_a_large_batch():
    """The recording's last sample (sent at the start) is stored once: with 64 stacked runs
    CVODES advances 64 samples a call, so the attack has two blocks and the second must not
    overwrite it (lag = t_final - start replays it at t_final)."""
    dt, start, t_final = 0.01, 1.0, 2.0
    N1 = round(t_final / dt) + 1
    marker = 1.0 + np.arange(N1) / 1000.0
    sc = _rest_scenario(
        marker, dt=dt, t_final=t_final, attack=wm.ReplayAttack(start, lag=t_final - start)
    )
    runs = wm.simulate_batch(sc, list(range(64)), batch_size=64)
    S, N = round(start / dt), N1 - 1
    for res in (runs[0], runs[-1]):
        assert res.y_received[0, N] == res.y_sent[0, S] == marker[S]
        np.testing.assert_array_equal(res.y_received[0, S:], marker[: N1 - S])


@pytest.mark.parametrize("replace_input", [False, True])
def test_the_plant_input_under_attack_is_the_offset_added_or_in_place(replace_input):
    res = wm.simulate(_attacked_linear(-0.4, replace_input=replace_input), seed=2)
    S = round(1.6 / 0.02)
    np.testing.assert_array_equal(res.u_plant[:, :S], res.u[:, :S])  # healthy: u itself
    expected = -0.4 + (0.0 if replace_input else res.u[:, S:])
    np.testing.assert_allclose(res.u_plant[:, S:], expected, rtol=0, atol=1e-12)
    assert np.abs(res.u[:, S:]).max() > 1e-2  # so the two readings differ


def test_anchors_drawn_ahead_are_the_same_across_block_boundaries():
    """Three stacked runs advance 4096 // 3 = 1365 samples a call, so the anchors drawn 4096
    ahead straddle the blocks; each run's theta equals its run alone (one block of 4096)."""
    sc = wm.Scenario(
        wm.plants.single_link_robot(),
        paper_gains("paper-opt"),
        t_final=50.0,
        dt=0.01,
        watermark=make_watermark("chaotic"),
        noise=wm.UniformNoise(0.05, 0.05),
    )
    batch = wm.simulate_batch(sc, [5, 6, 7], batch_size=3)
    for seed, res in zip([5, 6, 7], batch, strict=True):
        np.testing.assert_array_equal(res.theta, wm.simulate(sc, seed=seed).theta)
