"""What a Monte-Carlo run leaves behind: a small record from which every statistic follows.

A :class:`RunRecord` keeps the outcome at the threshold the run was simulated with and,
so that any *other* threshold can be applied without re-simulation, the record values of
the running maximum of g: over the healthy samples ``t < T`` and, restarted at the attack
start, over ``[T, t_final]``.  For a threshold ``c`` the first alarm of each part is the
first record whose value exceeds ``c`` (``g > c`` first happens at a new maximum), so the
false alarm, the detection and the delay at ``c`` are exact (docs/montecarlo.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, as_vector
from ..exceptions import FileFormatError, InvalidInputError
from ..simulation.result import SimulationResult
from ..simulation.scenario import Scenario
from ..simulation.summary import RunSummary, window_max

__all__ = [
    "DetectionWindows",
    "RunRecord",
    "record_from_result",
    "records_from_results",
    "running_max_records",
]

_TOL = 1e-9  # time comparisons on the sample grid


@dataclass(frozen=True)
class DetectionWindows:
    """Windows of the index D = max g on ``after`` / max g on ``before`` (ERRATA 8).

    Attributes
    ----------
    before : (float, float)
        Healthy window, both ends included: the paper's ``(20, 69)``.
    after : (float, float) or None
        Attack window ``(T, t_final)``; None without an attack.
    """

    before: tuple[float, float]
    after: tuple[float, float] | None

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> DetectionWindows:
        """The paper's windows, generalised: ``before = [20, T - 1]``, ``after = [T, t_final]``.

        The first 20 s (transient from x0 and the filling of the detector window) and the
        last second before the attack are left out, as in the paper's ``[20, 69]`` for
        ``T = 70``.  If ``T - 1 <= 20`` the window starts at sigma (the first full window;
        0 if ``sigma >= T``) and ends at ``T - 1``, or at ``T`` when that leaves nothing.
        Without an attack, ``before = [20 or sigma, t_final]``.
        """
        return cls.for_times(scenario.attack.start, scenario.detector.window, scenario.t_final)

    @classmethod
    def for_times(cls, T: float | None, sigma: float, t_final: float) -> DetectionWindows:
        """:meth:`for_scenario` from the attack start T (None: no attack), the detector
        window sigma and the horizon."""
        end = t_final if T is None else float(T)
        b0 = 20.0 if end - 1.0 > 20.0 else (sigma if sigma < end else 0.0)
        b1 = end - 1.0 if end - 1.0 > b0 else end
        if T is None:
            return cls(before=(b0, t_final), after=None)
        return cls(before=(b0, b1), after=(float(T), t_final))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "before": list(self.before),
            "after": None if self.after is None else list(self.after),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DetectionWindows:
        """Inverse of :meth:`to_dict`."""
        after = data.get("after")
        b = data["before"]
        return cls(before=(float(b[0]), float(b[1])), after=None if after is None else
                   (float(after[0]), float(after[1])))  # fmt: skip


def running_max_records(t: FloatArray, g: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Times and values where the running maximum of ``g`` increases (the first sample
    included).  The first ``k`` with ``g[k] > c`` is always such a record."""
    return _running_max_rows(t, g[None])[0]


def _running_max_rows(t: FloatArray, G: FloatArray) -> list[tuple[FloatArray, FloatArray]]:
    """:func:`running_max_records` of each row of ``G`` ``(B, N)``, over all rows at once."""
    if G.shape[1] == 0:
        return [(np.zeros(0), np.zeros(0)) for _ in range(G.shape[0])]
    if G.strides[1] != G.itemsize:  # scans along rows that stride across memory are slow
        G = np.ascontiguousarray(G)
    prev = np.maximum.accumulate(G, axis=1)
    new = np.ones(G.shape, dtype=bool)
    np.greater(G[:, 1:], prev[:, :-1], out=new[:, 1:])
    return [
        (np.array(t[row], dtype=np.float64), np.array(g[row], dtype=np.float64))
        for g, row in zip(G, new, strict=True)
    ]


def _first_above(times: FloatArray, values: FloatArray, c: float | None) -> float | None:
    if c is None:
        return None
    above = values > c
    return float(times[np.argmax(above)]) if above.any() else None


def _frozen(name: str, value: Any) -> FloatArray:
    arr = as_vector(name, value)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RunRecord:
    """Summary of one Monte-Carlo run.

    Attributes
    ----------
    index, seed : int
        Run number in the batch and the seed ``wm.simulate`` takes to reproduce it.
    threshold : float or None
        Threshold the alarm fields below refer to.
    first_alarm, false_alarm, detection_delay
        As in :class:`~wmcasadi.SimulationResult`, at ``threshold``.
    max_g_before, max_g_after : float or None
        max g on the windows of :class:`DetectionWindows` (None without an attack): the
        windows of D, ``[20, T - 1]`` and ``[T, t_final]`` in the paper's protocol.
        ``max_g_before`` is *not* the false-alarm window: a false alarm at ``c`` is an
        alarm at any healthy sample ``t < T`` from ``t = 0``, i.e. ``max_healthy > c``
        (docs/montecarlo.md, "Which samples count").
    D : float or None
        ``max_g_after / max_g_before`` (None when undefined).
    left_box, box_exit_time, watermark_power
        As in :class:`~wmcasadi.SimulationResult`.
    attack_start : float or None
        T; the healthy part of the run is ``t < T`` (the whole run without attack).
    healthy_end : float
        Length of the healthy part: T, or t_final without an attack.
    healthy_times, healthy_values : ndarray
        Records of the running max of g over the healthy samples.
    attack_times, attack_values : ndarray
        Records of the running max of g over ``[T, t_final]`` (empty without an attack).
    """

    index: int
    seed: int
    threshold: float | None
    first_alarm: float | None
    false_alarm: bool
    detection_delay: float | None
    max_g_before: float | None
    max_g_after: float | None
    D: float | None
    left_box: bool
    box_exit_time: float | None
    watermark_power: float
    attack_start: float | None
    healthy_end: float
    healthy_times: FloatArray
    healthy_values: FloatArray
    attack_times: FloatArray
    attack_values: FloatArray

    def __post_init__(self) -> None:
        for name in ("healthy_times", "healthy_values", "attack_times", "attack_values"):
            object.__setattr__(self, name, _frozen(name, getattr(self, name)))
        if self.healthy_times.size != self.healthy_values.size or (
            self.attack_times.size != self.attack_values.size
        ):
            raise InvalidInputError("record times and values must have the same length")

    @property
    def max_healthy(self) -> float:
        """max g over the healthy samples (``-inf`` if there are none)."""
        return float(self.healthy_values[-1]) if self.healthy_values.size else -np.inf

    @property
    def max_attack(self) -> float:
        """max g over ``[T, t_final]`` (``-inf`` without an attack)."""
        return float(self.attack_values[-1]) if self.attack_values.size else -np.inf

    def max_healthy_before(self, t_end: float) -> float:
        """max g over the healthy samples with ``t < t_end`` (``-inf`` if none)."""
        sel = self.healthy_times < t_end - _TOL
        return float(self.healthy_values[sel][-1]) if sel.any() else -np.inf

    def false_alarm_time(self, threshold: float | None) -> float | None:
        """First healthy alarm ``g > threshold``, over every sample ``t < T`` from ``t = 0``
        (the whole run without an attack); None if none."""
        return _first_above(self.healthy_times, self.healthy_values, threshold)

    def detection_time(self, threshold: float | None) -> float | None:
        """First alarm at or after the attack start (None if none)."""
        return _first_above(self.attack_times, self.attack_values, threshold)

    def alarms_at(self, threshold: float | None) -> tuple[float | None, bool, float | None]:
        """``(first_alarm, false_alarm, detection_delay)`` at another threshold, exactly as
        :class:`~wmcasadi.SimulationResult` defines them (the delay on the grid)."""
        fa = self.false_alarm_time(threshold)
        det = self.detection_time(threshold)
        delay = None
        if det is not None and self.attack_start is not None:
            delay = round(det - self.attack_start, 9)
        return (fa if fa is not None else det), fa is not None, delay

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (floats round-trip exactly through ``json``)."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            out[name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunRecord:
        """Inverse of :meth:`to_dict`."""
        try:
            return cls(**{name: data[name] for name in cls.__dataclass_fields__})
        except (KeyError, TypeError) as exc:
            raise FileFormatError(f"malformed run record: {exc}") from exc


def _finite_or_none(value: float) -> float | None:
    return float(value) if np.isfinite(value) else None


def record_from_result(
    result: SimulationResult | RunSummary, index: int, windows: DetectionWindows
) -> RunRecord:
    """The :class:`RunRecord` of a simulated run (a full result or its summary)."""
    return records_from_results([result], [index], windows)[0]


def records_from_results(
    results: Sequence[SimulationResult | RunSummary],
    indices: Sequence[int],
    windows: DetectionWindows,
) -> tuple[RunRecord, ...]:
    """:func:`record_from_result` of every run, the running maxima and window maxima over
    all runs at once when they share the sample grid and attack start (a chunk's runs do).
    The grid ``t`` must increase (a simulation's and a loaded file's do): the samples
    before the attack are then its first ones."""
    if len(results) != len(indices):
        raise InvalidInputError(f"{len(results)} results but {len(indices)} indices")
    if not results:
        return ()
    t, T = results[0].t, results[0].attack_start
    if any(r.attack_start != T or not _same_grid(r.t, t) for r in results[1:]):
        return tuple(rec for r, i in zip(results, indices, strict=True)
                     for rec in records_from_results([r], [i], windows))  # fmt: skip
    G = np.stack([r.g for r in results])
    # the samples before the attack are a prefix of the increasing grid: views of G's rows
    # (a mask G[:, healthy] would copy into Fortran order: 13 against 2 ms per 64 runs)
    k = t.size if T is None else int(np.searchsorted(t, T - _TOL, side="left"))
    healthy_rows = _running_max_rows(t[:k], G[:, :k])
    attack_rows = _running_max_rows(t[k:], G[:, k:])
    before = window_max(t, G, *windows.before)
    after = None if windows.after is None else window_max(t, G, *windows.after)
    return tuple(
        _record(
            r,
            int(i),
            float(before[b]),
            None if after is None else float(after[b]),
            healthy_rows[b],
            attack_rows[b],
        )  # fmt: skip
        for b, (r, i) in enumerate(zip(results, indices, strict=True))
    )


def _same_grid(a: FloatArray, b: FloatArray) -> bool:
    return a is b or (a.shape == b.shape and bool(np.array_equal(a, b)))


def _record(
    result: SimulationResult | RunSummary,
    index: int,
    before: float,
    after: float | None,
    healthy: tuple[FloatArray, FloatArray],
    attack: tuple[FloatArray, FloatArray],
) -> RunRecord:
    T = result.attack_start
    D = None
    if after is not None and before > 0 and np.isfinite(before):
        D = _finite_or_none(after / before)
    return RunRecord(
        index=index,
        seed=int(result.seed if result.seed is not None else -1),
        threshold=result.threshold,
        first_alarm=result.first_alarm,
        false_alarm=bool(result.false_alarm),
        detection_delay=result.detection_delay,
        max_g_before=_finite_or_none(before),
        max_g_after=None if after is None else _finite_or_none(after),
        D=D,
        left_box=bool(result.left_box),
        box_exit_time=result.box_exit_time,
        watermark_power=float(result.watermark_power),
        attack_start=T,
        healthy_end=float(T if T is not None else result.t[-1]),
        healthy_times=healthy[0],
        healthy_values=healthy[1],
        attack_times=attack[0],
        attack_values=attack[1],
    )
