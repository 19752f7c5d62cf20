"""Streaming in bounded memory (issue 7 item 5): the run goes through CasADi in chunks, keeps
``trace_points`` samples and exact statistics, and its memory does not grow with the horizon.
References: the same scenario with every sample kept, one-shot draws of the random inputs,
and other chunk sizes (all bit for bit)."""

from __future__ import annotations

import dataclasses
import tracemalloc

import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.simulation import _memory

_TRACES = ("t", "x", "xhat", "theta", "y_sent", "y_received", "u", "u_plant", "xi", "residual",
           "energy", "g", "alarms")  # fmt: skip


@pytest.fixture(scope="module")
def replay(robot) -> wm.Scenario:
    return wm.Scenario(
        robot,
        paper_gains("paper-opt"),
        t_final=30.0,
        watermark=wm.BernoulliWatermark(period=0.07),
        attack=wm.ReplayAttack(18.0, lag=15.0, input_offset=0.2),
        detector=wm.ResidualEnergyDetector(window=1.0, threshold=9.5e-4),
        box=([-0.5] * 4, [0.5] * 4),
    )


def test_decimated_traces_are_samples_of_the_full_run_and_statistics_exact(replay):
    with pytest.warns(UserWarning, match="left the certificate's state box"):
        full = wm.simulate(replay, seed=5)
    assert full.first_alarm is not None and full.detection_delay is not None  # non-trivial
    assert full.false_alarm and full.left_box
    with pytest.warns(UserWarning, match="left the certificate's state box"):
        dec = wm.simulate(dataclasses.replace(replay, trace_points=31), seed=5)
    assert dec.trace_stride == 100 and dec.t.size == 31
    keep = np.arange(0, 3001, 100)
    for name in _TRACES:
        np.testing.assert_array_equal(getattr(dec, name), getattr(full, name)[..., keep])
    for name in ("first_alarm", "detection_delay", "false_alarm", "left_box", "box_exit_time"):
        assert getattr(dec, name) == getattr(full, name), name
    assert dec.g_peak == full.g.max() == full.g_peak
    assert dec.watermark_power == pytest.approx(full.watermark_power, rel=1e-13)
    # an uneven stride keeps the last sample too
    odd = wm.simulate(dataclasses.replace(replay, trace_points=8, box=None), seed=5)
    assert odd.trace_stride == 429 and odd.t[-1] == 30.0 and odd.t.size == 8
    np.testing.assert_array_equal(odd.g, full.g[np.r_[np.arange(0, 3001, 429), 3000]])


@pytest.mark.parametrize("chunk", [1, 7, 640])
def test_results_do_not_depend_on_the_chunk_size(replay, monkeypatch, chunk):
    sc = dataclasses.replace(replay, box=None, t_final=20.0, attack=wm.ReplayAttack(12.0))
    ref = wm.simulate_batch(sc, [3, 4], batch_size=2)
    monkeypatch.setattr(_memory, "CHUNK_RUN_STEPS", 2 * chunk)  # chunk steps per run
    got = wm.simulate_batch(sc, [3, 4], batch_size=2)
    for a, b in zip(ref, got, strict=True):
        for name in _TRACES:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.first_alarm, a.detection_delay) == (b.first_alarm, b.detection_delay)


def test_anchors_integrated_per_batch_equal_the_shared_ones(robot, monkeypatch):
    sc = wm.Scenario(
        robot, paper_gains("paper-opt"), t_final=12.0,
        watermark=wm.ChaoticWatermark.rossler_prototype4(), attack=wm.ReplayAttack(7.0),
    )  # fmt: skip
    ref = wm.simulate(sc, seed=2)
    monkeypatch.setattr(_memory, "SHARED_ANCHOR_BYTES", 0)  # as for a horizon of days
    assert not _memory.shares_anchors(sc)
    got = wm.simulate(sc, seed=2)
    for name in _TRACES:
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))


def test_signal_samplers_give_the_one_shot_draws(rng):
    sizes = [int(k) for k in rng.integers(0, 40, 60)]
    total = sum(sizes)
    wms = [wm.BernoulliWatermark(0.05), wm.GaussianWatermark(), wm.GaussianWatermark(0.03)]
    for w in wms:
        ref = w.samples(2, total, 0.01, np.random.default_rng(8))
        take = w.sampler(2, total, 0.01, np.random.default_rng(8))
        np.testing.assert_array_equal(np.hstack([take(k) for k in sizes]), ref)
    seq = wm.NoiseSequence(rng.normal(size=(3, total)), rng.normal(size=(1, total)))
    for noise in (wm.UniformNoise([0.1, 0.2, 0.3], 0.05), wm.NoNoise(), seq):
        ref = noise.sample(3, 1, total, np.random.default_rng(9))
        take = noise.sampler(3, 1, total, np.random.default_rng(9))
        blocks = [take(k) for k in sizes]
        for j in range(2):
            np.testing.assert_array_equal(np.hstack([b[j] for b in blocks]), ref[j])
    chaotic = wm.ChaoticWatermark.rossler_prototype4()
    take = chaotic.anchor_sampler(total, 0.01)
    np.testing.assert_array_equal(np.hstack([take(k) for k in sizes]), chaotic.states(total, 0.01))


def test_memory_does_not_grow_with_the_horizon(robot):
    """numpy allocations (tracemalloc) of a decimated run: 100 s and 1000 s need the same."""
    sc = wm.Scenario(robot, paper_gains("paper-opt"), watermark=wm.BernoulliWatermark(),
                     trace_points=101, detector=wm.ResidualEnergyDetector(2.0, 1e-3))  # fmt: skip
    wm.simulate(sc)  # compile outside the measurement
    peaks = {}
    for t_final in (100.0, 1000.0):
        long = dataclasses.replace(sc, t_final=t_final)
        # the smaller of two peaks: one call may also grow the interpreter's table of
        # interned strings (1.9 MB, seen when other tests ran first), whatever the horizon
        measured = []
        for _ in range(2):
            tracemalloc.start()
            try:
                res = wm.simulate(long, seed=1)
                measured.append(tracemalloc.get_traced_memory()[1])
            finally:
                tracemalloc.stop()
        peaks[t_final] = min(measured)
        assert res.t.size == 101 and res.t[-1] == t_final
        assert peaks[t_final] <= _memory.estimate_memory(long, 1, 1).total
    # full traces of the long run would be 100001 samples x 161 bytes = 16 MB, and the
    # former one-shot parameter and output arrays 45 MB more
    assert peaks[1000.0] < 1.2 * peaks[100.0] + 2**20, peaks
    assert peaks[1000.0] < 8 * 2**20, peaks
