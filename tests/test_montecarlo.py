"""Monte Carlo against hand computations from individually simulated runs (robot and a
3-state plant with a finite box and D != 0), seeds and chaotic starts, thresholds of the
three kinds, executors (serial, process pool, Dask LocalCluster), traces, serialisation."""

from __future__ import annotations

import dataclasses
import json
import sys
import warnings

import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.experiments.montecarlo import default_chunk_size, plan_chunks
from wmcasadi.experiments.seeds import CALIBRATION
from wmcasadi.paper.constants import paper_gains

RUNS = 10


@pytest.fixture(scope="module")
def robot_scenario() -> wm.Scenario:
    return wm.Scenario(
        wm.plants.single_link_robot(),
        paper_gains("paper-opt"),
        t_final=16.0,
        watermark=wm.ChaoticWatermark.rossler_prototype4(),
        attack=wm.ReplayAttack(10.0),
        detector=wm.ResidualEnergyDetector(window=2.0, threshold=0.05),
    )


@pytest.fixture(scope="module")
def three_state_scenario() -> wm.Scenario:
    """Hand-chosen LQR gains (linearisation at 0), box |x1| <= 2, D = 1, Bernoulli watermark;
    the replay lets the open-loop unstable plant drift, so some runs leave the box."""
    gains = wm.Gains([[3.3, 2.49, 1.09]], [[0.98], [0.98], [0.34]], [[0.5]], name="lqr")
    return wm.Scenario(
        wm.plants.three_state_example(),
        gains,
        t_final=12.0,
        watermark=wm.BernoulliWatermark(0.1),
        attack=wm.ReplayAttack(8.0),
        detector=wm.ResidualEnergyDetector(window=1.0, threshold=0.5),
        noise=wm.UniformNoise(0.02, 0.02),
        box=([-2.0, -np.inf, -np.inf], [2.0, np.inf, np.inf]),
    )


@pytest.fixture(scope="module")
def robot_mc(robot_scenario) -> wm.MonteCarloResult:
    return wm.monte_carlo(
        robot_scenario, RUNS, seed=7, executor="serial", chunk_size=4, progress=False,
        keep_traces=(0, 5),
    )  # fmt: skip


def _singles(scenario, result):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return [wm.simulate(scenario, seed=r.seed) for r in result.records]


def _between(values: np.ndarray, q: float) -> float:
    """A threshold halfway between two consecutive sorted values near quantile q (away from
    every value, so batch-vs-single differences of 1e-7 cannot flip an alarm)."""
    v = np.sort(values)
    j = min(max(int(q * len(v)), 1), len(v) - 1)
    return float((v[j - 1] + v[j]) / 2)


def _by_hand(singles, c: float, start: float):
    """Detection rate (strict), false-alarm share, delays and D straight from the runs."""
    fa, det, delays = [], [], []
    for s in singles:
        alarms = s.g > c
        healthy = s.t < start - 1e-9
        f = bool(alarms[healthy].any())
        after = alarms & ~healthy
        d = bool(after.any())
        fa.append(f)
        det.append(d and not f)
        if d and not f:
            delays.append(s.t[np.argmax(after)] - start)
    return np.array(fa), np.array(det), np.array(delays)


@pytest.mark.parametrize("which", ["robot", "three_state"])
def test_statistics_match_hand_computation_from_single_runs(
    which, robot_scenario, three_state_scenario, robot_mc
):
    if which == "robot":
        sc, res = robot_scenario, robot_mc
        windows = ((2.0, 9.0), (10.0, 16.0))  # T - 1 <= 20: [sigma, T - 1] and [T, t_final]
    else:
        sc = three_state_scenario
        with pytest.warns(UserWarning, match="runs left the certificate's state box"):
            res = wm.monte_carlo(sc, RUNS, seed=3, executor="serial", chunk_size=4, progress=False)
        windows = ((1.0, 7.0), (8.0, 12.0))
    singles = _singles(sc, res)
    start = sc.attack.start
    assert res.windows.before == windows[0] and res.windows.after == windows[1]
    for r, s in zip(res.records, singles, strict=True):
        assert r.seed == wm.run_seed(res.seed, r.index) == s.seed
        # the batch run equals its single run up to the batch-vs-single tolerance
        # (documented: 1e-8 relative on g; g before the attack is small, so absolute there)
        tol = 1e-6 * s.g.max()
        assert r.max_g_after == pytest.approx(s.max_g(*windows[1]), abs=tol)
        assert r.max_g_before == pytest.approx(s.max_g(*windows[0]), abs=tol)
        assert r.D == pytest.approx(s.detection_index(*windows), rel=1e-5)
        assert (r.first_alarm, r.false_alarm, r.detection_delay) == (
            s.first_alarm, s.false_alarm, s.detection_delay,
        )  # fmt: skip
        assert r.left_box == s.left_box
        assert r.watermark_power == pytest.approx(s.watermark_power, rel=1e-9)
    if which == "three_state":
        assert 0 < sum(r.left_box for r in res.records) < RUNS
    peaks_h = np.array([s.g[s.t < start - 1e-9].max() for s in singles])
    peaks_a = np.array([s.g[s.t >= start - 1e-9].max() for s in singles])
    for c in (_between(peaks_a, 0.5), _between(peaks_h, 0.6), sc.detector.threshold):
        at = res.at_threshold(c)
        fa, det, delays = _by_hand(singles, c, start)
        st = at.statistics
        assert st.false_alarm.count == fa.sum() and st.detection.count == det.sum()
        assert st.detection_any.count == (peaks_a > c).sum()
        assert st.detection_given_no_false_alarm.total == (~fa).sum()
        assert at.detection_rate == pytest.approx(det.mean(), abs=1e-15)
        if delays.size:
            assert st.delay.mean == pytest.approx(delays.mean(), abs=1e-9)
            assert st.delay.max == pytest.approx(delays.max(), abs=1e-9)
            assert st.delay.median == pytest.approx(np.median(delays), abs=1e-9)
        # false alarms per hour: monitored until the first alarm or T
        exposure = [
            s.t[np.argmax(s.g > c)] if f else start for s, f in zip(singles, fa, strict=True)
        ]
        assert st.healthy_hours == pytest.approx(sum(exposure) / 3600, rel=1e-12)
        assert st.false_alarms_per_hour == pytest.approx(fa.sum() / (sum(exposure) / 3600))
    D = np.array([s.detection_index(*windows) for s in singles])
    assert res.D.mean == pytest.approx(D.mean(), rel=1e-5)
    assert res.D.quantiles[0.5] == pytest.approx(np.median(D), rel=1e-5)


def test_a_run_reproduces_alone_and_chaotic_starts_differ(robot_scenario, robot_mc):
    rec = robot_mc.records[3]
    single = wm.simulate(robot_scenario, seed=rec.seed)
    assert single.first_alarm == rec.first_alarm
    assert single.g.max() == pytest.approx(max(rec.max_healthy, rec.max_attack), rel=1e-6)
    # every run starts the generator at its own point on the attractor, drawn from its seed
    starts = np.array([tr.theta[:, 0] for tr in robot_mc.traces.values()])
    assert starts.shape == (2, 3) and np.abs(starts[0] - starts[1]).max() > 1e-3
    assert np.all(np.linalg.norm(starts, axis=1) < 3.0)  # attractor extent about 2.4
    np.testing.assert_array_equal(robot_mc.traces[5].theta, wm.simulate(
        robot_scenario, seed=robot_mc.records[5].seed).theta)  # fmt: skip


def test_seeds_are_spawned_and_streams_disjoint():
    ss = np.random.SeedSequence(7, spawn_key=(0, 3))
    assert wm.run_seed(7, 3) == int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))
    evaluation = {wm.run_seed(7, i) for i in range(500)}
    calibration = {wm.run_seed(7, i, CALIBRATION) for i in range(500)}
    assert len(evaluation) == 500 and not evaluation & calibration


def test_default_chunks_are_equal_at_most_64_and_not_fewer_than_3():
    # by hand: ceil(runs / max(ceil(runs / 64), min(runs, 4)))
    want = {1: 1, 3: 1, 6: 2, 10: 3, 64: 16, 128: 32, 200: 50, 256: 64, 257: 52, 1000: 63}
    assert {r: default_chunk_size(r) for r in want} == want
    for runs in range(1, 700):
        c = default_chunk_size(runs)
        chunks = plan_chunks(runs, c, ())
        assert c <= 64 and len(chunks) >= min(runs, 3)  # 5 runs: 3 chunks of 2
        assert c * len(chunks) - runs < len(chunks)  # padding: under one run per chunk


def test_plan_chunks_are_fixed_by_index():
    assert plan_chunks(10, 4, ()) == [(0, 1, 2, 3), (4, 5, 6, 7), (8, 9)]
    assert plan_chunks(10, 4, {0, 1, 2, 3, 5}) == [(4, 6, 7), (8, 9)]


def test_roc_at_own_threshold_reproduces_the_rates(robot_mc, three_state_scenario):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        other = wm.monte_carlo(three_state_scenario, RUNS, seed=3, executor="serial",
                               chunk_size=4, progress=False)  # fmt: skip
    for res in (robot_mc, other):
        roc = res.roc()
        assert np.all(np.diff(roc.false_alarm_rate) <= 0) and np.all(np.diff(roc.thresholds) > 0)
        for c in [res.threshold, *roc.thresholds[1:]]:
            at = res.at_threshold(c)
            assert roc.at(c) == (at.false_alarm_rate, at.detection_rate,
                                 at.statistics.detection_any.rate)  # fmt: skip
        assert roc.at(-np.inf)[0] == 1.0 and roc.at(np.inf)[1] == 0.0


def test_at_threshold_equals_a_batch_simulated_with_that_threshold(robot_scenario, robot_mc):
    c = _between(np.array([r.max_attack for r in robot_mc.records]), 0.5)
    again = wm.monte_carlo(
        robot_scenario, RUNS, seed=7, executor="serial", chunk_size=4, progress=False, threshold=c
    )
    assert again.to_dict(records=False) | {"seconds": 0, "threshold_kind": "x"} == (
        robot_mc.at_threshold(c).to_dict(records=False) | {"seconds": 0, "threshold_kind": "x"}
    )
    for r in again.records:
        assert (r.first_alarm, r.false_alarm, r.detection_delay) == r.alarms_at(c)


def test_result_round_trips_through_strict_json(robot_mc):
    text = json.dumps(robot_mc.to_dict(), allow_nan=False)
    back = wm.MonteCarloResult.from_dict(json.loads(text))
    assert back.to_dict() == robot_mc.to_dict()
    row = robot_mc.table_row()
    assert set(row) == {"runs", "detection_rate", "detection_rate_ci", "mean_delay",
                        "max_delay", "false_alarm_rate", "D_mean", "threshold",
                        "threshold_kind", "seconds"}  # fmt: skip
    assert "detection" in robot_mc.summary()


def _numbers(res: wm.MonteCarloResult) -> dict:
    d = res.to_dict()
    d.pop("seconds")
    d.pop("store")
    return d


def test_process_pool_and_serial_give_the_same_numbers(robot_scenario, robot_mc):
    pool = wm.monte_carlo(robot_scenario, RUNS, seed=7, chunk_size=4, workers=2, progress=False)
    assert _numbers(pool) == _numbers(robot_mc)


def test_dask_local_cluster_gives_the_same_numbers(robot_scenario, robot_mc):
    distributed = pytest.importorskip("distributed")
    # two worker threads in this process: chunks are serialised by run_chunk's lock
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:  # fmt: skip
        res = wm.monte_carlo(robot_scenario, RUNS, seed=7, chunk_size=4, progress=False,
                             executor=client.get_executor())  # fmt: skip
    assert _numbers(res) == _numbers(robot_mc)


@pytest.mark.slow
def test_dask_process_workers_give_the_same_numbers(robot_scenario, robot_mc):
    pytest.importorskip("distributed")
    res = wm.monte_carlo(robot_scenario, RUNS, seed=7, chunk_size=4, progress=False,
                         executor="dask", workers=2)  # fmt: skip
    assert _numbers(res) == _numbers(robot_mc)


def test_dask_missing_gives_the_pip_hint(monkeypatch):
    from wmcasadi.experiments.executors import dask_executor

    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails as if absent
    with pytest.raises(ModuleNotFoundError, match=r'pip install "wmcasadi\[dask\]"'):
        dask_executor(1)


def test_progress_bar_shows_runs_and_detection_rate(robot_scenario, capsys):
    wm.monte_carlo(robot_scenario, 2, seed=1, executor="serial", chunk_size=2, progress=True)
    err = capsys.readouterr().err
    assert "2/2" in err and "detection=" in err


def test_three_threshold_kinds(robot_scenario):
    poly = wm.JacobianPolytope.from_box(robot_scenario.plant, -np.inf, np.inf)
    theory = wm.threshold_for("theory", robot_scenario, poly=poly)
    direct = wm.theorem1_threshold(poly, robot_scenario.gains, robot_scenario.noise)
    assert theory.kind == "theory" and theory.value == pytest.approx(direct.threshold, rel=1e-9)
    cert = wm.threshold_for("certified", robot_scenario, poly=poly)
    reach = wm.reachable_threshold(
        poly,
        robot_scenario.gains,
        robot_scenario.noise,
        dt=robot_scenario.dt,
        watermark_peak=wm.watermark_bounds(robot_scenario.watermark, 1, robot_scenario.dt)[0],
        watermark_rate=wm.watermark_bounds(robot_scenario.watermark, 1, robot_scenario.dt)[1],
    )
    assert cert.kind == "certified" and cert.value == pytest.approx(reach.threshold, rel=1e-9)
    assert cert.value < theory.value  # the sampled-loop certificate is the tighter one here
    with pytest.raises(wm.InvalidInputError, match="threshold kind"):
        wm.threshold_for("tight", robot_scenario)


def test_empirical_threshold_is_an_order_statistic_of_disjoint_healthy_runs(robot_scenario):
    th = wm.calibrate_threshold(robot_scenario, 19, false_alarm=0.1, seed=5, executor="serial")
    healthy = wm.Scenario(
        robot_scenario.plant, robot_scenario.gains, t_final=10.0,
        watermark=robot_scenario.watermark, detector=robot_scenario.detector,
    )  # fmt: skip
    seeds = [wm.run_seed(5, i, CALIBRATION) for i in range(19)]
    assert not set(seeds) & {wm.run_seed(5, i) for i in range(19)}
    peaks = np.sort([r.g[r.t < 10.0 - 1e-9].max() for r in wm.simulate_batch(healthy, seeds)])
    k = int(np.ceil(20 * 0.9))  # rank 18 of 19
    assert th.kind == "empirical" and th.details["rank"] == k
    assert th.value == pytest.approx(peaks[k - 1], rel=1e-6)
    assert "<= 0.1" in th.details["guarantee"]
    res = wm.monte_carlo(robot_scenario, 4, seed=5, executor="serial", progress=False, threshold=th)
    assert res.threshold_kind == "empirical" and res.threshold == th.value


def test_bad_arguments_are_refused(robot_scenario):
    with pytest.raises(wm.InvalidInputError, match="runs"):
        wm.monte_carlo(robot_scenario, 0, seed=1)
    with pytest.raises(wm.InvalidInputError, match="executor"):
        wm.monte_carlo(robot_scenario, 1, seed=1, executor="threads", progress=False)
    with pytest.raises(wm.InvalidInputError, match="workers"):
        wm.monte_carlo(robot_scenario, 1, seed=1, workers=0, progress=False)
    decimated = dataclasses.replace(robot_scenario, trace_points=100)
    with pytest.raises(wm.InvalidInputError, match="trace_points=None"):
        wm.monte_carlo(decimated, 1, seed=1, progress=False)


def test_plots_return_figure_and_axes(robot_mc):
    for kind in ("roc", "delays", "D", "peaks"):
        fig, ax = robot_mc.plot(kind)
        assert ax.get_xlabel()
        fig.clf()
    with pytest.raises(ValueError, match="unknown plot kind"):
        robot_mc.plot("pie")
