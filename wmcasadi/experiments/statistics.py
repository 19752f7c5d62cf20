r"""Monte-Carlo statistics from run records, at any threshold (docs/montecarlo.md).

Definitions, for ``n`` runs and a threshold ``c`` (alarm: ``g > c`` on the sample grid):

- *false alarm*: an alarm at a healthy sample ``t < T``, from ``t = 0`` (anywhere without
  an attack), i.e. ``max_healthy > c``; not only on the D window ``[20, T - 1]`` of
  ``max_g_before``.  ``false_alarm`` is the share of runs with one;
- *false alarms per hour*: runs are monitored from ``t = 0`` until their first alarm or the
  end of the healthy part ``T``; with ``k`` false alarms over the total monitored healthy
  time ``H`` hours, the rate is ``k / H`` (the maximum-likelihood rate of first alarms of a
  Poisson process, censored at ``T``; exact Poisson interval on ``k``);
- *detection* (strict, the default): no false alarm and an alarm in ``[T, t_final]``, as a
  share of all runs; ``detection_any`` counts any alarm in ``[T, t_final]`` (an alarm that
  began before the attack included), ``detection_given_no_false_alarm`` divides the strict
  count by the runs without a false alarm;
- *delay*: first alarm in ``[T, t_final]`` minus ``T`` over the detected runs (strict or
  any); mean, median, max and a t interval of the mean.

Proportions carry Clopper-Pearson intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy import special  # beta, t, chi2 quantiles as scipy.stats gives them, 0.3 s less to import

from .._io import jsonable
from .._validation import FloatArray
from ..exceptions import InvalidInputError
from .records import RunRecord

__all__ = [
    "clopper_pearson",
    "mean_interval",
    "poisson_interval",
    "Proportion",
    "DelayStatistics",
    "Distribution",
    "ThresholdStatistics",
    "RocCurve",
    "threshold_statistics",
    "roc_curve",
    "distribution",
]

#: Quantiles reported for D.
QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def _level(level: float) -> float:
    if not 0.0 < level < 1.0:
        raise InvalidInputError(f"level must be in (0, 1); got {level}")
    return float(level)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval of a binomial proportion ``k / n``.

    ``lo = Beta(a/2; k, n-k+1)``, ``hi = Beta(1-a/2; k+1, n-k)`` quantiles (``betaincinv``),
    ``a = 1 - level`` (0 and 1 at the ends); ``(nan, nan)`` for ``n = 0``.
    """
    a = 1.0 - _level(level)
    if n == 0:
        return float("nan"), float("nan")
    if not 0 <= k <= n:
        raise InvalidInputError(f"need 0 <= k <= n; got k={k}, n={n}")
    lo = 0.0 if k == 0 else float(special.betaincinv(k, n - k + 1, a / 2))
    hi = 1.0 if k == n else float(special.betaincinv(k + 1, n - k, 1 - a / 2))
    return lo, hi


def mean_interval(values: Any, level: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean, ``mean -+ t_{1-a/2, n-1} s / sqrt(n)`` (nan if n < 2)."""
    x = np.asarray(values, dtype=np.float64)
    if x.size < 2:
        return float("nan"), float("nan")
    half = float(
        special.stdtrit(x.size - 1, 0.5 + _level(level) / 2) * x.std(ddof=1) / np.sqrt(x.size)
    )
    m = float(x.mean())
    return m - half, m + half


def poisson_interval(k: int, level: float = 0.95) -> tuple[float, float]:
    """Exact interval of a Poisson mean from ``k`` events (chi-square form)."""
    a = 1.0 - _level(level)
    lo = 0.0 if k == 0 else float(special.gammaincinv(k, a / 2))
    return lo, float(special.gammaincinv(k + 1, 1 - a / 2))


@dataclass(frozen=True)
class Proportion:
    """``count`` of ``total`` runs, the rate and its Clopper-Pearson interval."""

    count: int
    total: int
    rate: float
    ci: tuple[float, float]

    @classmethod
    def of(cls, count: int, total: int, level: float) -> Proportion:
        """From counts."""
        rate = count / total if total else float("nan")
        return cls(int(count), int(total), float(rate), clopper_pearson(count, total, level))


@dataclass(frozen=True)
class DelayStatistics:
    """Detection delays in seconds (``nan`` when no run was detected)."""

    count: int
    mean: float
    median: float
    max: float
    min: float
    ci_mean: tuple[float, float]

    @classmethod
    def of(cls, delays: Any, level: float) -> DelayStatistics:
        """From the delays of the detected runs."""
        d = np.asarray(delays, dtype=np.float64)
        if d.size == 0:
            nan = float("nan")
            return cls(0, nan, nan, nan, nan, (nan, nan))
        return cls(int(d.size), float(d.mean()), float(np.median(d)), float(d.max()),
                   float(d.min()), mean_interval(d, level))  # fmt: skip


@dataclass(frozen=True)
class Distribution:
    """Count, mean and quantiles (``QUANTILES``) of a sample (D)."""

    count: int
    mean: float
    quantiles: dict[float, float]


def distribution(values: Any) -> Distribution:
    """:class:`Distribution` of the finite values."""
    x = np.asarray([v for v in values if v is not None], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return Distribution(0, float("nan"), {q: float("nan") for q in QUANTILES})
    qs = np.quantile(x, QUANTILES)
    return Distribution(
        int(x.size), float(x.mean()), {q: float(v) for q, v in zip(QUANTILES, qs, strict=True)}
    )


@dataclass(frozen=True)
class ThresholdStatistics:
    """Detection, false alarms and delays at one threshold (definitions: module docstring).

    Attributes
    ----------
    threshold : float or None
    runs : int
    detection, detection_any, detection_given_no_false_alarm : Proportion
    false_alarm : Proportion
    false_alarms_per_hour : float
    false_alarms_per_hour_ci : (float, float)
    healthy_hours : float
        Total monitored healthy time H.
    delay, delay_any : DelayStatistics
        Delays of the strictly detected runs, and of every run with an alarm after T.
    level : float
        Confidence level of the intervals.
    """

    threshold: float | None
    runs: int
    detection: Proportion
    detection_any: Proportion
    detection_given_no_false_alarm: Proportion
    false_alarm: Proportion
    false_alarms_per_hour: float
    false_alarms_per_hour_ci: tuple[float, float]
    healthy_hours: float
    delay: DelayStatistics
    delay_any: DelayStatistics
    level: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (non-finite values as None)."""
        return jsonable(asdict(self))


def threshold_statistics(
    records: Sequence[RunRecord], threshold: float | None, *, level: float = 0.95
) -> ThresholdStatistics:
    """Statistics of ``records`` at ``threshold``, from their running-max records alone."""
    n = len(records)
    fa = np.zeros(n, dtype=bool)
    exposure = np.zeros(n)
    det_any = np.zeros(n, dtype=bool)
    delays = np.full(n, np.nan)
    for j, r in enumerate(records):
        _, fa[j], delay = r.alarms_at(threshold)
        t_fa = r.false_alarm_time(threshold)
        exposure[j] = r.healthy_end if t_fa is None else t_fa
        if delay is not None:
            det_any[j], delays[j] = True, delay
    strict = det_any & ~fa
    hours = float(exposure.sum() / 3600.0)
    k_fa = int(fa.sum())
    per_hour = k_fa / hours if hours > 0 else float("nan")
    lo, hi = poisson_interval(k_fa, level)
    return ThresholdStatistics(
        threshold=threshold,
        runs=n,
        detection=Proportion.of(int(strict.sum()), n, level),
        detection_any=Proportion.of(int(det_any.sum()), n, level),
        detection_given_no_false_alarm=Proportion.of(int(strict.sum()), int((~fa).sum()), level),
        false_alarm=Proportion.of(k_fa, n, level),
        false_alarms_per_hour=per_hour,
        false_alarms_per_hour_ci=(lo / hours, hi / hours) if hours > 0 else (np.nan, np.nan),
        healthy_hours=hours,
        delay=DelayStatistics.of(delays[strict], level),
        delay_any=DelayStatistics.of(delays[det_any], level),
        level=level,
    )


@dataclass(frozen=True)
class RocCurve:
    """Detection rate against false-alarm rate as the threshold sweeps.

    Entry 0 is the threshold ``-inf`` (every run alarms); entry ``j >= 1`` is the ``j``-th
    smallest distinct per-run maximum of g (healthy or attack part): rates there hold for
    every threshold up to the next entry.
    """

    thresholds: FloatArray
    false_alarm_rate: FloatArray
    detection_rate: FloatArray
    detection_rate_any: FloatArray

    def at(self, threshold: float) -> tuple[float, float, float]:
        """``(false_alarm_rate, detection_rate, detection_rate_any)`` at ``threshold``."""
        j = int(np.searchsorted(self.thresholds, threshold, side="right")) - 1
        return (float(self.false_alarm_rate[j]), float(self.detection_rate[j]),
                float(self.detection_rate_any[j]))  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return jsonable(asdict(self))


def roc_curve(records: Sequence[RunRecord]) -> RocCurve:
    """ROC from the per-run maxima: at ``c`` a run alarms falsely iff its healthy maximum
    exceeds ``c`` and is detected iff its attack-part maximum does (strict: and not falsely)."""
    if not records:
        raise InvalidInputError("roc_curve needs at least one run")
    H = np.array([r.max_healthy for r in records])
    A = np.array([r.max_attack for r in records])
    values = np.concatenate([H, A])
    c = np.r_[-np.inf, np.unique(values[np.isfinite(values)])]
    n = len(records)

    def above(x: FloatArray) -> Any:  # count of x > c, for every c
        return n - np.searchsorted(np.sort(x), c, side="right")

    fa, any_ = above(H), above(A)
    strict = any_ - above(np.minimum(A, H))  # A > c and H <= c
    return RocCurve(
        thresholds=c,
        false_alarm_rate=np.asarray(fa / n, dtype=np.float64),
        detection_rate=np.asarray(strict / n, dtype=np.float64),
        detection_rate_any=np.asarray(any_ / n, dtype=np.float64),
    )
