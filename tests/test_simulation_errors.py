"""Error paths of the simulation (issue 7, items 5-7): a failing or blowing-up loop gives one
SimulationError naming the first quantity that went non-finite and when, with a quiet
stderr and the partial run; a run that would not fit in memory is refused before anything
is allocated; a non-Scenario is refused naming the argument."""

from __future__ import annotations

import re
import tracemalloc

import casadi as ca
import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.simulation import _memory


def _zero_gains(n: int) -> wm.Gains:
    return wm.Gains(K=np.zeros((1, n)), L=np.zeros((n, 1)), G=[[0.0]])


def _quadratic_scenario(**kw) -> wm.Scenario:
    """x' = x^2 from x0 = 1: x(t) = 1 / (1 - t) escapes to infinity at t = 1."""
    x = ca.SX.sym("x", 1)
    plant = wm.Plant(x, x**2, [[1.0]], [[1.0]], [[0.0]])
    return wm.Scenario(plant, _zero_gains(1), t_final=3.0, x0=[1.0], noise=wm.NoNoise(), **kw)


def _tank_scenario(q: float = 0.5) -> wm.Scenario:
    """Three levels; h3' = -sqrt(h3) - q drains below 0 at t* = 2 (1 - q ln(1 + 1/q)) from h3 = 1,
    while h1 = e^{-t} and h2 stay the larger states."""
    h = ca.SX.sym("h", 3)
    f = ca.vertcat(-h[0], h[0] - h[1], -ca.sqrt(h[2]) - q)
    with pytest.warns(UserWarning, match=r"f\(0\)"):
        plant = wm.Plant(
            h, f, [[0.0], [0.0], [0.0]], [[1.0, 0.0, 0.0]], [[0.0]], state_names=["h1", "h2", "h3"]
        )
    return wm.Scenario(
        plant, _zero_gains(3), t_final=3.0, x0=[1.0, 1.0, 1.0], noise=wm.NoNoise(),
        rtol=1e-10, atol=1e-12,
    )  # fmt: skip


def test_finite_time_blowup_is_one_quiet_error_with_partial_result(capfd):
    sc = _quadratic_scenario(rtol=1e-10, atol=1e-12)
    with pytest.raises(wm.SimulationError) as info:
        wm.simulate(sc)
    err = capfd.readouterr().err
    assert len(err.splitlines()) < 5, err[:2000]  # CasADi printed 10,735 lines before
    msg = str(info.value)
    m = re.search(r"plant state x1 \(x\[0\]\) blew up at t = (\S+) s", msg)
    assert m, msg
    assert abs(float(m.group(1)) - 1.0) < 1e-3  # analytic escape time
    assert "escapes to infinity in finite time" in msg and "rtol=1e-10" in msg
    part = info.value.partial
    assert isinstance(part, wm.SimulationResult)
    # the step [0.99, 1.00] fails: the partial run holds the samples 0, 0.01, ..., 0.99
    assert len(part.t) == 100 and part.t[-1] == pytest.approx(0.99)
    np.testing.assert_allclose(part.x[0], 1.0 / (1.0 - part.t), rtol=1e-5)
    assert part.settings["stopped_at"] == pytest.approx(0.99)


def test_default_tolerances_blowup_names_the_state_not_the_largest(capfd):
    with pytest.raises(wm.SimulationError, match=r"plant state x1 \(x\[0\]\) blew up at t = 0\.99"):
        wm.simulate(_quadratic_scenario())
    assert len(capfd.readouterr().err.splitlines()) < 5


def test_sqrt_of_negative_level_names_the_state_the_operation_and_the_time(capfd):
    q = 0.5
    t_star = 2.0 * (1.0 - q * np.log(1.0 + 1.0 / q))  # 0.901388 s
    with pytest.raises(wm.SimulationError) as info:
        wm.simulate(_tank_scenario(q))
    assert len(capfd.readouterr().err.splitlines()) < 5
    msg = str(info.value)
    m = re.search(r"plant state h3 \(x\[2\]\) = (\S+) left the domain of sqrt at t = (\S+) s", msg)
    assert m, msg
    assert 0.0 <= float(m.group(1)) < 1e-3  # the level just before it crossed 0
    assert abs(float(m.group(2)) - t_star) < 1e-4
    assert "h1" not in msg.split("Hint")[0]  # not "largest state h1"
    part = info.value.partial
    assert part.t[-1] == pytest.approx(np.floor(t_star / 0.01) * 0.01)
    np.testing.assert_allclose(part.x[0], np.exp(-part.t), rtol=1e-8)  # h1 = e^{-t}
    assert np.all(part.x[2] > 0)


def test_observer_leaving_the_domain_is_named_with_its_expression():
    h = ca.SX.sym("h", 2)
    f = ca.vertcat(-ca.sqrt(h[0] - h[1] + 1.0) - 0.3, ca.SX(0.0))
    with pytest.warns(UserWarning, match=r"f\(0\)"):
        plant = wm.Plant(h, f, [[0.0], [0.0]], [[1.0, 0.0]], [[0.0]], state_names=["h1", "h2"])
    # the plant starts far from the edge, the observer near it: the observer fails first
    sc = wm.Scenario(
        plant, _zero_gains(2), t_final=5.0, x0=[5.0, 0.0], xhat0=[0.5, 0.2], noise=wm.NoNoise()
    )
    with pytest.raises(wm.SimulationError) as info:
        wm.simulate(sc)
    msg = str(info.value)
    assert "sqrt(((h1_hat-h2_hat)+1)) in f(xhat) left the domain of sqrt at t = 1.33" in msg
    assert "observer states there: h1_hat = -0.8" in msg


def test_batch_failure_names_the_seed_and_carries_that_run():
    x = ca.SX.sym("x", 1)
    with pytest.warns(UserWarning, match=r"f\(0\)"):
        plant = wm.Plant(x, x**2 - 1.0, [[1.0]], [[1.0]], [[0.0]])  # unstable at x = +1
    sc = wm.Scenario(
        plant, _zero_gains(1), t_final=20.0, x0=[1.0], noise=wm.UniformNoise(0.05, 0.0)
    )
    alone = {}
    for s in range(6):
        try:
            wm.simulate(sc, seed=s)
            alone[s] = None
        except wm.SimulationError as exc:
            alone[s] = exc.partial.t[-1]
    failing = [s for s, t in alone.items() if t is not None]
    assert failing and len(failing) < 6  # noise decides on which side of x = 1 a run leaves
    with pytest.raises(
        wm.SimulationError, match=r"\[run (\d) of this batch is seed (\d)\]"
    ) as info:
        wm.simulate_batch(sc, list(range(6)))
    seed = int(re.search(r"is seed (\d)", str(info.value)).group(1))
    assert seed in failing and info.value.partial.seed == seed


def test_cvodes_work_limit_is_not_called_a_blowup(robot):
    sc = wm.Scenario(
        robot, paper_gains("paper-opt"), t_final=4.0, solver_options={"max_num_steps": 2}
    )
    with pytest.raises(
        wm.SimulationError, match=r"CVODES failed on the step.*max_num_steps"
    ) as info:
        wm.simulate(sc)
    assert "blew up" not in str(info.value) and info.value.partial.t[-1] == 0.0


@pytest.mark.parametrize("bad", [None, "scenario", 3, {"t_final": 10.0}])
def test_non_scenario_is_refused_naming_the_argument(bad):
    with pytest.raises(wm.InvalidInputError, match=r"scenario must be a wmcasadi\.Scenario"):
        wm.simulate(bad)
    with pytest.raises(wm.InvalidInputError, match=r"scenario must be a wmcasadi\.Scenario"):
        wm.simulate_batch(bad, [0, 1])


def test_bad_seeds_and_batch_size_are_refused(robot):
    sc = wm.Scenario(robot, paper_gains("paper-opt"), t_final=2.0)
    with pytest.raises(wm.InvalidInputError, match="seeds must be a sequence"):
        wm.simulate_batch(sc, None)  # type: ignore[arg-type]
    with pytest.raises(wm.InvalidInputError, match="batch_size must be an integer >= 1"):
        wm.simulate_batch(sc, [0], batch_size=0)
    with pytest.raises(wm.InvalidInputError, match="trace_points must be an integer >= 2"):
        wm.Scenario(robot, paper_gains("paper-opt"), trace_points=1)


def test_horizon_that_does_not_fit_is_refused_before_allocating(robot, monkeypatch):
    """The audit's t_final = 1e5 s at dt = 0.01 (1e7 steps), as a batch of 64 full traces."""
    monkeypatch.setattr(_memory, "available_memory", lambda: (16 * 2**30, "a 16 GB test machine"))
    sc = wm.Scenario(
        robot,
        paper_gains("paper-opt"),
        t_final=1e5,
        watermark=wm.ChaoticWatermark.rossler_prototype4(),
    )
    tracemalloc.start()
    try:
        with pytest.raises(wm.InvalidInputError) as info:
            wm.simulate_batch(sc, list(range(64)))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2**20  # refused before any trace, input or anchor was allocated
    msg = str(info.value)
    for part in (
        "t_final = 100000 s", "dt = 0.01 s", "10000000 steps", "64 run(s)", "batch_size = 64",
        "16 GiB of memory available", "a 16 GB test machine", "trace_points",
    ):  # fmt: skip
        assert part in msg, msg
    # By hand: 64 results of 1e7 + 1 samples, each with 20 float64 rows (t 1, x 4, xhat 4,
    # theta 3, y_sent, y_received, u, u_plant, xi, residual, energy, g 1 each) and one bool.
    expected = 64 * (10**7 + 1) * (8 * 20 + 1)
    est = _memory.estimate_memory(sc, 64, 64)
    assert est.parts["traces"] == expected
    assert f"traces {expected / 2**30:.3g} GiB" in msg
    # with few trace points the same horizon fits: traces shrink to 64 x 1001 samples
    import dataclasses

    small = _memory.estimate_memory(dataclasses.replace(sc, trace_points=1001), 64, 64)
    assert small.parts["traces"] == 64 * 1001 * (8 * 20 + 1)
    assert small.total < 2**30


def test_trace_estimate_is_what_a_result_holds(robot):
    """The per-run trace estimate against the bytes of real results (full and decimated)."""
    import dataclasses

    sc = wm.Scenario(
        robot,
        paper_gains("paper-opt"),
        t_final=6.0,
        watermark=wm.ChaoticWatermark.rossler_prototype4(),
    )
    for s in (sc, dataclasses.replace(sc, trace_points=50)):
        res = wm.simulate_batch(s, [0, 1, 2], batch_size=2)  # 4 runs computed, 3 returned
        held = sum(getattr(res[0], f).nbytes for f in wm.SimulationResult.__dataclass_fields__
                   if isinstance(getattr(res[0], f), np.ndarray))  # fmt: skip
        assert _memory.estimate_memory(s, 3, 2).parts["traces"] == 4 * held


def test_huge_batch_is_refused_even_with_decimated_traces(robot, monkeypatch):
    monkeypatch.setattr(_memory, "available_memory", lambda: (16 * 2**30, "a 16 GB test machine"))
    sc = wm.Scenario(robot, paper_gains("paper-opt"), t_final=1e5, trace_points=101)
    with pytest.raises(wm.InvalidInputError, match=r"batch_size = 1000000.*compile"):
        wm.simulate_batch(sc, list(range(10**6)), batch_size=10**6)


def test_tiny_dt_is_refused_and_the_hint_names_the_largest_part(robot, monkeypatch):
    """The audit's --dt 1e-9 (1e11 steps): numpy ran out of memory; now one clear refusal."""
    monkeypatch.setattr(_memory, "available_memory", lambda: (16 * 2**30, "a 16 GB test machine"))
    sc = wm.Scenario(robot, paper_gains("paper-opt"), t_final=100.0, dt=1e-9,
                     attack=wm.ReplayAttack(70.0))  # fmt: skip
    with pytest.raises(
        wm.InvalidInputError, match=r"dt = 1e-09 s \(100000000000 steps\).*trace_points"
    ):
        wm.simulate(sc)
    import dataclasses

    few = dataclasses.replace(sc, trace_points=1001)  # traces fit; the recording does not
    with pytest.raises(wm.InvalidInputError, match=r"recording 447 GiB.*shorten the replay"):
        wm.simulate(few)


def test_rk4_blowup_names_the_first_sample_above_the_bound_and_the_run():
    # x' = x^2 from 1 on the fast path (box [-2, 2] for its step bound): the loop's RK4 at
    # h = dt, written out here, first exceeds BLOWUP_BOUND = 1e8 at sample 101 (t = 1.01 s)
    x = ca.SX.sym("x", 1)
    plant = wm.Plant(x, x**2, [[1.0]], [[1.0]], [[0.0]])
    sc = wm.Scenario(plant, _zero_gains(1), t_final=3.0, x0=[1.0], noise=wm.NoNoise(),
                     integrator="rk4", box=([-2.0], [2.0]))  # fmt: skip

    def rk4(v: float, h: float = 0.01) -> float:
        k1 = v * v
        k2 = (v + h / 2 * k1) ** 2
        k3 = (v + h / 2 * k2) ** 2
        k4 = (v + h * k3) ** 2
        return v + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    v, k = 1.0, 0
    while abs(v) <= 1e8:
        v, k = rk4(v), k + 1
    with pytest.raises(wm.SimulationError) as info:
        wm.simulate_batch(sc, [3, 4])
    pattern = r"x1 \(x\[0\]\) blew up at t = (\S+) s \(value (\S+)\) in run 0 of"
    m = re.search(pattern, str(info.value))
    assert m, str(info.value)
    assert float(m.group(1)) == pytest.approx(k * 0.01, abs=1e-9) and k == 101
    assert float(m.group(2)) == pytest.approx(v, rel=1e-2)  # printed with 3 digits
    assert info.value.run == 0
