"""The frozen result of one closed-loop run, with plotting hooks and npz save/load."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._io import jsonable, output_path
from .._validation import FloatArray
from ..exceptions import InvalidInputError
from ._result_file import ARRAYS, KIND, read_result_file
from .summary import window_max

__all__ = ["SimulationResult"]

_KIND = KIND
_ARRAYS = tuple(ARRAYS)


@dataclass(frozen=True, slots=True, eq=False)
class SimulationResult:
    """One closed-loop run; arrays are time-last ``(size, n_times)`` as in python-control.

    Values at ``t[k]`` of sampled signals (y, u, xi, residual) are the ones held on
    ``[t_k, t_k+1)``: the observer receives ``y_received[:, k]`` over that step.

    Attributes
    ----------
    t : ndarray, shape (N + 1,)
        Sample grid 0, dt, ..., t_final.
    x, xhat : ndarray, shape (n, N + 1)
        Plant and observer states.
    theta : ndarray, shape (n_theta, N + 1)
        Internal states of the watermark generator (empty for sampled watermarks).
    y_sent : ndarray, shape (p, N + 1)
        Measurements transmitted by the sensor, ``C x + D u_plant + nu`` (noise included).
    y_received : ndarray, shape (p, N + 1)
        What the observer received: ``y_sent`` or, during replay, the recording.
    u, u_plant : ndarray, shape (m, N + 1)
        Controller output ``-K xhat + G xi`` and the input the plant received (u^a).
    xi : ndarray, shape (m, N + 1)
        Watermark.
    residual : ndarray, shape (p, N + 1)
        ``y_received - yhat`` at the sample times.
    energy : ndarray, shape (N + 1,)
        ``int_0^t ||residual||^2`` (CVODES accumulator).
    g : ndarray, shape (N + 1,)
        Detector monitoring signal (eq. detector).
    threshold : float or None
        Detector threshold vartheta.
    alarms : ndarray of bool, shape (N + 1,)
        ``g > threshold``.
    first_alarm : float or None
        Time of the first alarm.
    detection_delay : float or None
        First alarm at or after the attack start, minus the start (None: not detected).
    false_alarm : bool
        An alarm at some sample ``t < T`` before the attack, from ``t = 0`` (anywhere when
        there is no attack).
    attack_start : float or None
        Replay start T.
    left_box : bool
        x or xhat left the certificate's state box (the certificates then say nothing).
    box_exit_time : float or None
        First time outside the box.
    watermark_power : float
        Average ``||xi||^2`` over the run (left side of eq. watermark_bound at t_final).
    seed : int or None
        Seed of the random inputs (None for a batch-free deterministic call).
    settings : dict
        JSON-able description of the scenario that produced the result.
    trace_stride : int
        The traces hold every ``trace_stride``-th sample of the run and its last one
        (``Scenario.trace_points``); 1 keeps them all.  The statistics above (alarms,
        delay, false alarm, watermark power, box exit, ``g_peak``) cover every sample
        either way; :meth:`max_g` and :meth:`detection_index` use the kept samples.
    g_peak : float or None
        Largest g over every sample of the run (None in files written before it existed).
    """

    t: FloatArray
    x: FloatArray
    xhat: FloatArray
    theta: FloatArray
    y_sent: FloatArray
    y_received: FloatArray
    u: FloatArray
    u_plant: FloatArray
    xi: FloatArray
    residual: FloatArray
    energy: FloatArray
    g: FloatArray
    threshold: float | None
    alarms: NDArray[np.bool_]
    first_alarm: float | None
    detection_delay: float | None
    false_alarm: bool
    attack_start: float | None
    left_box: bool
    box_exit_time: float | None
    watermark_power: float
    seed: int | None
    settings: dict[str, Any]
    trace_stride: int = 1
    g_peak: float | None = None

    def __post_init__(self) -> None:
        for name in _ARRAYS:
            getattr(self, name).setflags(write=False)

    # ------------------------------------------------------------ indices
    def max_g(self, t_start: float, t_end: float) -> float:
        """max of g over ``t_start <= t <= t_end`` (NaN if the range holds no sample)."""
        return float(window_max(self.t, self.g, t_start, t_end))

    def detection_index(
        self,
        before: tuple[float, float] | None = None,
        after: tuple[float, float] | None = None,
    ) -> float:
        """Paper's D = max g on ``after`` / max g on ``before`` (ERRATA 8).

        Defaults: the paper's ``(20, 69)`` and ``(70, 100)`` for its protocol; otherwise
        ``(window, attack_start)`` and ``(attack_start, t_final)``. An empty window raises.
        """
        t_final = float(self.t[-1])
        start = self.attack_start
        if before is None or after is None:
            if start == 70.0 and t_final == 100.0:
                before, after = before or (20.0, 69.0), after or (70.0, 100.0)
            elif start is None:
                raise InvalidInputError("detection_index needs an attack (attack_start is None)")
            else:
                window = float(self.settings.get("detector", {}).get("window", 0.0))
                before, after = before or (window, start), after or (start, t_final)
        values = self.max_g(*before), self.max_g(*after)
        if not all(np.isfinite(values)):
            raise InvalidInputError(
                f"detection_index: no sample of g in before={before} or after={after} "
                f"(the run covers [0, {t_final:g}] s)"
            )
        return values[1] / values[0]

    def peak_g(self) -> float:
        """Largest g of the run (over every sample, also when the traces are decimated)."""
        return float(self.g.max()) if self.g_peak is None else float(self.g_peak)

    def summary(self) -> str:
        """One paragraph for the console."""
        th = "none" if self.threshold is None else f"{self.threshold:.4g}"
        fa = "none" if self.first_alarm is None else f"{self.first_alarm:.2f} s"
        return (
            f"{self.settings.get('plant', 'plant')}: t_final={self.t[-1]:g} s, "
            f"watermark={self.settings['watermark']['name']}, attack_start={self.attack_start}, "
            f"threshold={th}, max g={self.peak_g():.4g}, first alarm={fa}, "
            f"false alarm={self.false_alarm}, left box={self.left_box}, "
            f"watermark power={self.watermark_power:.3g}, seed={self.seed}"
        )

    def to_dict(self, *, arrays: bool = False) -> dict[str, Any]:
        """JSON-ready record: the scalar outcomes and settings (and the signals if ``arrays``).

        Non-finite floats become None, so the dict serialises with ``allow_nan=False``.
        """

        out: dict[str, Any] = {
            "t_final": float(self.t[-1]),
            "dt": self.settings.get(
                "dt", float(self.t[1] - self.t[0]) if self.t.size > 1 else None
            ),
            "threshold": self.threshold,
            "first_alarm": self.first_alarm,
            "detection_delay": self.detection_delay,
            "false_alarm": self.false_alarm,
            "attack_start": self.attack_start,
            "left_box": self.left_box,
            "box_exit_time": self.box_exit_time,
            "watermark_power": self.watermark_power,
            "max_g": self.peak_g(),
            "seed": self.seed,
            "settings": self.settings,
        }
        if arrays:
            out["signals"] = {name: getattr(self, name) for name in _ARRAYS}
        return jsonable(out)

    # ------------------------------------------------------------ plotting
    def plot(self, kind: str = "detector", **kwargs: Any) -> Any:
        """Plot g with its threshold (``kind="detector"``, Figs. 4/6) or the states
        (``kind="states"``, Figs. 5/7); delegates to :mod:`wmcasadi.plotting`."""
        from ..plotting.simulation import plot_detector, plot_states

        if kind == "detector":
            return plot_detector(self, **kwargs)
        if kind == "states":
            return plot_states(self, **kwargs)
        raise ValueError(f"unknown plot kind {kind!r}; expected 'detector' or 'states'")

    # ------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (arrays + JSON metadata; readable with allow_pickle=False)."""
        meta = {
            "kind": _KIND,
            **{
                f.name: getattr(self, f.name)
                for f in fields(self)
                if f.name not in _ARRAYS and f.name != "settings"
            },
            "settings": self.settings,
        }
        arrays: dict[str, Any] = {name: np.asarray(getattr(self, name)) for name in _ARRAYS}
        path = output_path(path)
        try:
            with open(path, "wb") as fh:
                np.savez_compressed(fh, meta=np.array(json.dumps(meta)), **arrays)
        except OSError as exc:
            raise InvalidInputError(f"cannot write {path}: {exc.strerror or exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> SimulationResult:
        """Read a file written by :meth:`save`.

        Raises
        ------
        FileFormatError
            The file is not such an archive (for example a JSON design file), is truncated,
            or has a field of the wrong type or shape; the message names the file and field.
        """
        return cls(**read_result_file(path))
