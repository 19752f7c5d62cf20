"""The RK4 fast path (Scenario(integrator="rk4")) against CVODES and a tight reference.

The compiled loops are reused within the module (module-scoped scenarios; the C libraries
are cached on disk by content), so the JIT compilation is paid about once per session.
"""

from __future__ import annotations

import dataclasses
import json
import pickle
import warnings
from collections import OrderedDict

import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.cli.main import main
from wmcasadi.paper.constants import paper_gains
from wmcasadi.paper.setups import robot_scenario
from wmcasadi.signals import _compiled
from wmcasadi.simulation import _cache, _lanes
from wmcasadi.simulation.simulate import summarise_batch

T_FINAL, START = 30.0, 21.0  # a 30 s replay protocol (lag = start, replay of 9 s)


def _robot(watermark: str, **kw) -> wm.Scenario:
    return robot_scenario(
        paper_gains("paper-opt"),
        watermark=watermark,
        threshold=None,
        t_final=T_FINAL,
        attack_start=START,
        **kw,
    )


@pytest.fixture(scope="module")
def bernoulli() -> wm.Scenario:
    return _robot("bernoulli")


@pytest.fixture(scope="module")
def runs(bernoulli):
    """Seed 0 of the Bernoulli protocol: CVODES defaults, RK4 and CVODES at rtol 1e-11."""
    fast = dataclasses.replace(bernoulli, integrator="rk4")
    tight = dataclasses.replace(bernoulli, rtol=1e-11, atol=1e-13)
    return {
        "cvodes": wm.simulate(bernoulli, seed=0),
        "rk4": wm.simulate(fast, seed=0),
        "tight": wm.simulate(tight, seed=0),
    }


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_g_within_1e6_of_cvodes_and_1e7_of_a_tight_reference(runs):
    rk4, cv, tight = runs["rk4"], runs["cvodes"], runs["tight"]
    assert rk4.settings["integrator"] == "rk4" and rk4.settings["rk4_backend"] == "c"
    assert _rel(rk4.g, cv.g) <= 1e-6  # the stated accuracy against CVODES
    # RK4 at h = dt is more accurate than CVODES at its defaults on this slow plant
    assert _rel(rk4.g, tight.g) <= 1e-7
    assert _rel(rk4.g, tight.g) < _rel(cv.g, tight.g)
    assert _rel(rk4.x, tight.x) <= 1e-7 and _rel(rk4.xhat, tight.xhat) <= 1e-7
    # the replayed samples are the recording bit for bit on the fast path too
    lag = round(START / 0.01)
    k = np.arange(lag, rk4.t.size)
    np.testing.assert_array_equal(rk4.y_received[:, k], rk4.y_sent[:, k - lag])


def test_substeps_converge_at_fourth_order(bernoulli, runs):
    two = wm.simulate(dataclasses.replace(bernoulli, integrator="rk4", rk4_substeps=2), seed=0)
    e1 = np.abs(runs["rk4"].x - runs["tight"].x).max()
    e2 = np.abs(two.x - runs["tight"].x).max()
    assert two.settings["rk4_substeps"] == 2
    assert 8.0 < e1 / e2 < 32.0  # 16 for a fourth-order method


def test_same_statistics_as_cvodes_on_the_same_seeds(bernoulli):
    """Monte-Carlo records of both integrators: the same alarms at every threshold."""
    fast = dataclasses.replace(bernoulli, integrator="rk4")
    mc = {
        name: wm.monte_carlo(sc, 8, seed=3, executor="serial", progress=False, threshold=0.01)
        for name, sc in (("cvodes", bernoulli), ("rk4", fast))
    }
    a, b = mc["cvodes"], mc["rk4"]
    assert [r.seed for r in a.records] == [r.seed for r in b.records]
    levels = np.concatenate([[r.max_healthy, r.max_attack] for r in a.records])
    grid = np.quantile(levels, np.linspace(0.05, 0.95, 15))
    for ra, rb in zip(a.records, b.records, strict=True):
        for c in grid:
            assert ra.alarms_at(c) == rb.alarms_at(c)
        assert rb.max_g_after == pytest.approx(ra.max_g_after, rel=1e-6)
    assert b.detection_rate == a.detection_rate
    assert b.false_alarm_rate == a.false_alarm_rate
    assert b.at_threshold(grid[7]).detection_rate == a.at_threshold(grid[7]).detection_rate


def test_chaotic_watermark_same_anchors_same_g():
    """Both integrators restart theta from the same compiled anchors: g agrees as for the
    Bernoulli watermark, seed for seed, with each run's own random start."""
    sc = _robot("chaotic")
    fast = dataclasses.replace(sc, integrator="rk4")
    cv = wm.simulate_batch(sc, [5, 6], batch_size=2)
    rk = wm.simulate_batch(fast, [5, 6], batch_size=2)
    for a, b in zip(cv, rk, strict=True):
        np.testing.assert_array_equal(a.theta, b.theta)
        assert _rel(b.g, a.g) <= 1e-6
    assert not np.array_equal(rk[0].theta[:, 0], rk[1].theta[:, 0])  # own starts


def test_run_in_batch_equals_its_single_run_bit_for_bit(bernoulli, runs):
    fast = dataclasses.replace(bernoulli, integrator="rk4")
    batch = wm.simulate_batch(fast, [7, 0, 9], batch_size=3)
    np.testing.assert_array_equal(batch[1].g, runs["rk4"].g)
    np.testing.assert_array_equal(batch[1].x, runs["rk4"].x)
    summary = summarise_batch(fast, [7, 0, 9], batch_size=3)[1]
    np.testing.assert_array_equal(summary.g, runs["rk4"].g)
    assert summary.first_alarm == runs["rk4"].first_alarm
    assert summary.watermark_power == runs["rk4"].watermark_power


def test_refuses_a_loop_too_fast_for_the_step_and_names_both_numbers():
    A = np.array([[-4000.0, 0.0], [0.0, -1.0]])
    plant = wm.plants.linear_plant(A, [[1.0], [1.0]], [[1.0, 1.0]], [[0.0]], name="stiff")
    gains = wm.Gains(K=[[0.1, 0.1]], L=[[0.5], [0.5]], G=[[1.0]])
    det = wm.ResidualEnergyDetector(window=0.5)
    with pytest.raises(wm.InvalidInputError) as err:
        wm.Scenario(plant, gains, t_final=1.0, detector=det, integrator="rk4")
    msg = str(err.value)
    # the bound, computed here: spectral norms of the plant and observer blocks (linear
    # plant: one vertex); the observer block is the larger one
    K, L, Bm, C, D = gains.K, gains.L, plant.B, plant.C, plant.D
    lam = max(np.linalg.norm(A, 2), np.linalg.norm(A - Bm @ K - L @ C + L @ D @ K, 2))
    need = int(np.ceil(lam * 0.01))
    assert f"|lambda| = {lam:.4g} 1/s (observer block" in msg
    assert "h = dt / rk4_substeps = 0.01 / 1 = 0.01 s" in msg
    assert f"|lambda| h = {lam * 0.01:.3g} > 1" in msg and f"rk4_substeps >= {need}" in msg
    with pytest.raises(wm.InvalidInputError, match=f"rk4_substeps >= {need}"):
        wm.Scenario(plant, gains, t_final=1.0, detector=det, integrator="rk4",
                    rk4_substeps=need - 1)  # fmt: skip
    ok = wm.Scenario(plant, gains, t_final=1.0, detector=det, integrator="rk4", rk4_substeps=need)
    assert ok.rk4_substeps == need
    slow = wm.Scenario(plant, gains, t_final=1.0, detector=det, rtol=1e-10, atol=1e-12)
    a, b = wm.simulate(ok, seed=1), wm.simulate(slow, seed=1)  # the substeps make it work
    assert _rel(a.g, b.g) <= 1e-6 and _rel(a.x, b.x) <= 1e-6


def test_unbounded_jacobian_needs_a_box():
    setup = wm.plants.van_der_pol()
    plant = setup.plant
    n, m, p = plant.n_states, plant.n_inputs, plant.n_outputs
    gains = wm.Gains(K=np.zeros((m, n)), L=np.full((n, p), 0.5), G=np.eye(m))
    det = wm.ResidualEnergyDetector(window=0.5)
    with pytest.raises(wm.InvalidInputError, match=r"(?s)unbounded on R\^n.*Scenario\(box=") as err:
        wm.Scenario(plant, gains, t_final=1.0, detector=det, integrator="rk4")
    assert "integrator='cvodes'" in str(err.value)
    box = (setup.lower, setup.upper)
    wm.Scenario(plant, gains, t_final=1.0, detector=det, integrator="rk4", box=box)


def test_bad_integrator_settings_are_named(bernoulli):
    with pytest.raises(wm.InvalidInputError, match="integrator must be one of"):
        dataclasses.replace(bernoulli, integrator="euler")
    with pytest.raises(wm.InvalidInputError, match="rk4_substeps"):
        dataclasses.replace(bernoulli, integrator="rk4", rk4_substeps=0)


def _fresh_loops(monkeypatch) -> None:
    # compiled loops are cached by content; start from an empty cache so that the loop is
    # built (and compiled, or not) again under the patched compiler lookup
    monkeypatch.setattr(_cache, "_loops", OrderedDict())


def _scalar_c_run(monkeypatch, scenario: wm.Scenario) -> wm.SimulationResult:
    """``scenario`` on the lane kernel built without libmvec (libm's calls, as the VM)."""
    _fresh_loops(monkeypatch)
    with monkeypatch.context() as m:
        m.setattr(_lanes, "has_avx2", lambda: False)  # the scalar build
        res = wm.simulate(scenario, seed=0)
    assert res.settings["rk4_backend"] == "c" and "libmvec" not in res.settings["rk4_note"]
    _fresh_loops(monkeypatch)
    return res


def _agree_with_the_vector_build(vm: np.ndarray, vector: np.ndarray, note: str) -> None:
    """libmvec's functions are within 4 ulp of libm's: on this stable loop the traces agree
    to round-off (bit for bit without libmvec)."""
    if "libmvec" in note:
        np.testing.assert_allclose(vm, vector, rtol=1e-12, atol=0.0)
    else:
        np.testing.assert_array_equal(vm, vector)


def test_without_a_compiler_it_runs_on_the_vm_and_says_so(monkeypatch, bernoulli, runs):
    fast = dataclasses.replace(bernoulli, integrator="rk4")
    scalar = _scalar_c_run(monkeypatch, fast)
    monkeypatch.setattr(_compiled, "find_compiler", lambda: None)
    with pytest.warns(UserWarning, match="virtual machine.*no C compiler"):
        res = wm.simulate(fast, seed=0)
    assert res.settings["rk4_backend"] == "vm"
    assert "no C compiler" in res.settings["rk4_note"]
    # same operations in the same order: the VM and the scalar C code agree bit for bit
    np.testing.assert_array_equal(res.g, scalar.g)
    _agree_with_the_vector_build(res.g, runs["rk4"].g, runs["rk4"].settings["rk4_note"])


def test_a_failing_compiler_falls_back_to_the_vm(monkeypatch, tmp_path, bernoulli, runs):
    _fresh_loops(monkeypatch)
    scalar = _scalar_c_run(monkeypatch, dataclasses.replace(bernoulli, integrator="rk4"))
    fake = tmp_path / "cc"
    fake.write_text("#!/bin/sh\necho 'cc: internal error' >&2\nexit 3\n")
    fake.chmod(0o755)
    monkeypatch.setattr(_compiled, "find_compiler", lambda: str(fake))
    monkeypatch.setenv("WMCASADI_CACHE_DIR", str(tmp_path / "cache"))
    fast = dataclasses.replace(
        bernoulli, integrator="rk4", t_final=5.0, attack=wm.ReplayAttack(3.0)
    )
    with pytest.warns(UserWarning, match="virtual machine"):
        res = wm.simulate(fast, seed=0)
    assert res.settings["rk4_backend"] == "vm"
    assert (
        "failed (exit 3)" in res.settings["rk4_note"]
        and "internal error" in res.settings["rk4_note"]
    )
    # the same draws (time-major) and steps before the attack: a prefix of the 30 s run
    k = round(3.0 / 0.01)
    np.testing.assert_array_equal(res.g[:k], scalar.g[:k])
    _agree_with_the_vector_build(res.g[:k], runs["rk4"].g[:k], runs["rk4"].settings["rk4_note"])


def test_rk4_scenario_pickles_and_simulates_the_same(bernoulli, runs):
    fast = dataclasses.replace(bernoulli, integrator="rk4", rk4_substeps=1)
    copy = pickle.loads(pickle.dumps(fast))
    assert copy.integrator == "rk4" and copy.rk4_substeps == 1
    assert b"rk4_run" not in pickle.dumps(fast)  # no compiled code travels
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # found in the cache: no VM warning
        again = wm.simulate(copy, seed=0)
    np.testing.assert_array_equal(again.g, runs["rk4"].g)


def test_cli_simulate_and_montecarlo_take_the_integrator(capsys):
    common = ["--watermark", "bernoulli", "--t-final", "30", "--attack-start", "21"]
    assert main(["simulate", "--json", "--integrator", "rk4", *common]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert main(["simulate", "--json", *common]) == 0
    slow = json.loads(capsys.readouterr().out)
    assert fast["first_alarm"] == slow["first_alarm"]
    assert fast["max_g_after"] == pytest.approx(slow["max_g_after"], rel=1e-6)
    args = ["montecarlo", "--json", "--no-progress", "--runs", "4", "--executor", "serial"]
    assert main([*args, "--integrator", "rk4", "--threshold", "0.01", *common]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row["runs"] == 4 and 0.0 <= row["detection_rate"] <= 1.0
