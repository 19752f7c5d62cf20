"""What a Monte-Carlo run leaves without its traces: g on every sample and the statistics.

:func:`~wmcasadi.simulation.simulate.summarise_batch` returns these instead of full
:class:`~wmcasadi.SimulationResult` objects: the states, outputs and watermark traces are
never stored (they are most of a run's memory traffic on the fast path), while ``g`` and
every statistic are computed exactly as for a full result, from the same samples.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray

__all__ = ["RunSummary", "window_max"]


def window_max(t: FloatArray, g: FloatArray, t_start: float, t_end: float) -> Any:
    """max of ``g`` (``(..., N + 1)``, runs on the leading axes) over the samples
    ``t_start <= t <= t_end`` (NaN where the range holds no sample)."""
    sel = (t >= t_start - 1e-9) & (t <= t_end + 1e-9)
    if not sel.any():
        return np.full(g.shape[:-1], np.nan)
    return g[..., sel].max(axis=-1)


@dataclass(frozen=True, slots=True, eq=False)
class RunSummary:
    """g and the detector statistics of one run (the fields of :class:`SimulationResult`
    with the same names mean the same).

    Attributes
    ----------
    t, g : ndarray, shape (N + 1,)
        Sample grid and the detector's g on every sample.
    threshold, first_alarm, detection_delay, false_alarm, attack_start : as in SimulationResult
    left_box, box_exit_time, watermark_power, g_peak, seed : as in SimulationResult
    settings : mapping
        The scenario's settings, one read-only mapping shared by the summaries of a batch.
    """

    t: FloatArray
    g: FloatArray
    threshold: float | None
    first_alarm: float | None
    detection_delay: float | None
    false_alarm: bool
    attack_start: float | None
    left_box: bool
    box_exit_time: float | None
    watermark_power: float
    g_peak: float
    seed: int | None
    settings: Mapping[str, Any]

    def __post_init__(self) -> None:
        self.t.setflags(write=False)
        self.g.setflags(write=False)

    def max_g(self, t_start: float, t_end: float) -> float:
        """max of g over ``t_start <= t <= t_end`` (NaN if the range holds no sample)."""
        return float(window_max(self.t, self.g, t_start, t_end))

    @property
    def alarms(self) -> Any:
        """``g > threshold`` on every sample."""
        if self.threshold is None:
            return np.zeros(self.g.shape, dtype=bool)
        return self.g > self.threshold
