"""Monte-Carlo statistics against scipy and against counts written out by hand: intervals,
running-max records at any threshold, rates, delays, false alarms per hour, the ROC."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from wmcasadi.experiments.records import RunRecord, running_max_records
from wmcasadi.experiments.statistics import (
    clopper_pearson,
    mean_interval,
    poisson_interval,
    roc_curve,
    threshold_statistics,
)


@pytest.mark.parametrize("k,n", [(0, 10), (1, 10), (5, 10), (10, 10), (874, 1000), (3, 7)])
@pytest.mark.parametrize("level", [0.95, 0.9])
def test_clopper_pearson_matches_binomtest(k, n, level):
    ref = stats.binomtest(k, n).proportion_ci(confidence_level=level, method="exact")
    assert clopper_pearson(k, n, level) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_mean_interval_matches_scipy_t_interval(rng):
    x = rng.exponential(2.0, 25)
    ref = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert mean_interval(x) == pytest.approx(ref, rel=1e-12)
    assert all(np.isnan(mean_interval([1.0])))


def test_poisson_interval_is_the_gamma_quantile_form():
    # exact Poisson interval: Gamma(k) and Gamma(k + 1) quantiles (independent of chi2)
    for k in (1, 4, 30):
        assert poisson_interval(k) == pytest.approx(
            (stats.gamma.ppf(0.025, k), stats.gamma.ppf(0.975, k + 1)), rel=1e-10
        )
    assert poisson_interval(0)[0] == 0.0


def test_first_exceedance_is_a_running_max_record(rng):
    t = np.arange(400) * 0.01
    for _ in range(200):
        g = np.cumsum(rng.normal(0, 1, t.size)) + rng.normal(0, 3, t.size)
        rt, rv = running_max_records(t, g)
        assert np.all(np.diff(rv) > 0) and rv[-1] == g.max() and rt[0] == 0.0
        for c in rng.uniform(g.min() - 1, g.max() + 1, 5):
            first = t[np.argmax(g > c)] if (g > c).any() else None
            above = rv > c
            assert (rt[np.argmax(above)] if above.any() else None) == first


def _record(i, healthy, attack, T=10.0, dt=0.5, D=None):
    """A record from explicit g samples on [0, T) and [T, ...)."""
    th, hv = running_max_records(np.arange(len(healthy)) * dt, np.asarray(healthy, float))
    ta, av = running_max_records(T + np.arange(len(attack)) * dt, np.asarray(attack, float))
    return RunRecord(
        index=i, seed=i, threshold=None, first_alarm=None, false_alarm=False,
        detection_delay=None, max_g_before=None, max_g_after=None, D=D, left_box=False,
        box_exit_time=None, watermark_power=1.0, attack_start=T, healthy_end=T,
        healthy_times=th, healthy_values=hv, attack_times=ta, attack_values=av,
    )  # fmt: skip


@pytest.fixture
def toy_records():
    # healthy part t = 0, 0.5, ..., 9.5 (20 samples); attack part from T = 10 s
    h = np.full(20, 0.1)
    r0 = _record(0, h, [0.2, 0.5, 2.0, 3.0])  # detected at 11.0 s (c = 1)
    r1 = _record(1, np.r_[h[:6], 1.5, h[7:]], [0.2, 2.5])  # false alarm at 3.0 s, then after
    r2 = _record(2, h, [0.3, 0.4, 0.9])  # missed at c = 1
    r3 = _record(3, h, [1.2])  # detected at 10.0 s
    return [r0, r1, r2, r3]


def test_threshold_statistics_count_by_hand(toy_records):
    s = threshold_statistics(toy_records, 1.0)
    assert (s.false_alarm.count, s.detection.count, s.detection_any.count) == (1, 2, 3)
    assert s.detection.rate == 0.5 and s.detection_given_no_false_alarm.rate == 2 / 3
    assert s.delay.mean == pytest.approx((1.0 + 0.0) / 2) and s.delay.max == 1.0
    assert s.delay_any.count == 3 and s.delay_any.max == pytest.approx(1.0)
    hours = (10.0 + 3.0 + 10.0 + 10.0) / 3600  # r1 is monitored until its alarm at 3 s
    assert s.healthy_hours == pytest.approx(hours) and s.false_alarms_per_hour == 1 / hours
    lo, hi = poisson_interval(1)
    assert s.false_alarms_per_hour_ci == pytest.approx((lo / hours, hi / hours))
    # the record reproduces the run-level fields exactly as SimulationResult defines them
    assert toy_records[0].alarms_at(1.0) == (11.0, False, 1.0)
    assert toy_records[1].alarms_at(1.0) == (3.0, True, 0.5)
    assert toy_records[2].alarms_at(1.0) == (None, False, None)
    assert threshold_statistics(toy_records, None).detection.count == 0


def test_roc_sweeps_every_threshold(toy_records):
    roc = roc_curve(toy_records)
    for c in [-1.0, 0.05, 0.15, 0.95, 1.0, 1.3, 2.2, 2.8, 5.0, *roc.thresholds[1:]]:
        s = threshold_statistics(toy_records, c)
        assert roc.at(c) == (s.false_alarm.rate, s.detection.rate, s.detection_any.rate)
    assert roc.at(0.15) == (0.25, 0.75, 1.0)  # r1's healthy 1.5 alarms; all attack maxima do


def test_record_dict_round_trip(toy_records):
    r = toy_records[1]
    back = RunRecord.from_dict(r.to_dict())
    assert back.to_dict() == r.to_dict()
    np.testing.assert_array_equal(back.attack_values, r.attack_values)


def _summary(t, g, T, seed):
    from wmcasadi.simulation.summary import RunSummary

    return RunSummary(t=t, g=g, threshold=0.5, first_alarm=None, detection_delay=None,
                      false_alarm=False, attack_start=T, left_box=False, box_exit_time=None,
                      watermark_power=1.0, g_peak=float(np.nanmax(g)), seed=seed,
                      settings={})  # fmt: skip


def _by_hand(t, g, T, windows):
    """Record values of one run written out with Python loops (the oracle)."""

    def records(ts, vs):
        out_t, out_v, best = [], [], None
        for ti, vi in zip(ts, vs, strict=True):
            if best is None or vi > best:
                out_t.append(ti)
                out_v.append(vi)
                best = vi
        return out_t, out_v

    healthy = [k for k in range(t.size) if t[k] < T - 1e-9]
    attack = [k for k in range(t.size) if not t[k] < T - 1e-9]
    (b0, b1), (a0, a1) = windows.before, windows.after
    before = max(g[k] for k in range(t.size) if b0 - 1e-9 <= t[k] <= b1 + 1e-9)
    after = max(g[k] for k in range(t.size) if a0 - 1e-9 <= t[k] <= a1 + 1e-9)
    return records(t[healthy], g[healthy]), records(t[attack], g[attack]), before, after


def test_records_of_a_batch_are_each_runs_by_hand(rng):
    from wmcasadi.experiments.records import DetectionWindows, records_from_results

    t = np.arange(301) * 0.1  # 30 s, attack at 24 s
    windows = DetectionWindows(before=(2.0, 23.0), after=(24.0, 30.0))
    gs = [np.abs(np.cumsum(rng.normal(0, 1, t.size))) for _ in range(7)]
    gs[3][:] = 0.0  # a flat run: one record per part, D undefined
    batch = [_summary(t, g, 24.0, seed) for seed, g in enumerate(gs)]
    # the last two on another attack start: the batch falls back to run by run
    mixed = batch[:5] + [_summary(t, g, 20.0, 9) for g in gs[5:]]
    for results in (batch, mixed):
        recs = records_from_results(results, [10 + b for b in range(7)], windows)
        for b, (r, rec) in enumerate(zip(results, recs, strict=True)):
            (ht, hv), (at, av), before, after = _by_hand(t, r.g, r.attack_start, windows)
            assert rec.index == 10 + b and rec.seed == r.seed
            assert rec.attack_start == r.attack_start
            assert rec.healthy_times.tolist() == ht and rec.healthy_values.tolist() == hv
            assert rec.attack_times.tolist() == at and rec.attack_values.tolist() == av
            assert rec.max_g_before == before and rec.max_g_after == after
            assert rec.D == (after / before if before > 0 else None)
    with pytest.raises(Exception, match="2 results but 1 indices"):
        records_from_results(batch[:2], [0], windows)
