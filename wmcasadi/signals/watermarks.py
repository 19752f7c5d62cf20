r"""Watermark signals xi(t) added to the control, v = G xi (paper eq. watermark).

A watermark is anything that implements the small :class:`Watermark` protocol used by the
closed loop: it either has internal states integrated with the loop (a *dynamic* watermark,
like the chaotic one of Section V.C.1, :class:`~wmcasadi.ChaoticWatermark` in
:mod:`wmcasadi.chaotic`) or it draws one sample per sample step that is held
constant over the step (a *sampled* watermark, like the Bernoulli one of Section V.C.2).

Every watermark should satisfy the power bound (paper eq. watermark_bound)

.. math:: \frac{1}{t}\int_{t_0}^{t_0+t} \|\xi(s)\|^2 ds \le 1 \quad \forall t > 0.

A pointwise bound ``||xi(t)||^2 <= 1`` implies it for every window; the Bernoulli watermark
meets it with equality, the chaotic one is scaled to meet it pointwise on its attractor,
the Gaussian one only in expectation.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from .._validation import FloatArray, check_positive
from ..exceptions import InvalidInputError
from ._anchors import ANCHOR_SEGMENT, AnchorStream

__all__ = [
    "Watermark",
    "SampledWatermark",
    "DynamicWatermark",
    "NoWatermark",
    "BernoulliWatermark",
    "GaussianWatermark",
    "WatermarkSampler",
    "ANCHOR_SEGMENT",
]

#: ``take(k)`` returns the next ``k`` per-step samples, shape ``(m, k)``.
WatermarkSampler = Callable[[int], FloatArray]


class Watermark:
    """Protocol of a watermark signal xi(t) in R^m, as consumed by the closed loop.

    The loop evaluates ``xi = output(theta, sample)`` where ``theta`` are the watermark's
    internal states (integrated with the loop, ``theta' = rhs(theta)``, restarted at each
    sample step from :meth:`states`) and ``sample`` is the value drawn by :meth:`samples`
    for the current sample step (held constant over it).
    Subclass :class:`SampledWatermark` or :class:`DynamicWatermark` rather than this class.
    """

    #: Label used in settings, plots and the CLI.
    name: str = "watermark"

    #: True if :meth:`sampler` draws block by block (memory independent of the horizon).
    streams: ClassVar[bool] = False

    @property
    def n_states(self) -> int:
        """Number of internal states theta integrated with the loop (0 if none)."""
        return 0

    def initial_state(self) -> FloatArray:
        """Initial internal state theta(0), shape ``(n_states,)``."""
        return np.zeros(0)

    def rhs(self, theta: ca.SX) -> ca.SX:
        """Right-hand side theta' of the internal states (an SX of ``theta``)."""
        return ca.SX(0, 1)

    def output(self, theta: ca.SX, sample: ca.SX) -> ca.SX:
        """xi as an SX of the internal states and of the current sample (default: sample)."""
        return sample

    def samples(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> FloatArray:
        """Per-step samples, shape ``(n_inputs, n_samples)`` (time-last); zeros by default."""
        return np.zeros((n_inputs, n_samples))

    def sampler(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> WatermarkSampler:
        """Successive blocks of the ``n_samples`` samples that :meth:`samples` would return.

        ``take(k1)`` then ``take(k2)`` give columns ``[0, k1)`` and ``[k1, k1 + k2)``.  This
        default draws everything on the first call, or streams zeros if :meth:`samples` is
        not overridden (dynamic watermarks).
        """
        if type(self).samples is Watermark.samples:
            return lambda k: np.zeros((n_inputs, k))
        values = self.samples(n_inputs, n_samples, dt, rng)
        pos = 0

        def take(k: int) -> FloatArray:
            nonlocal pos
            pos += k
            return values[:, pos - k : pos]

        return take

    def rows_sampler(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> WatermarkSampler:
        """The samples of :meth:`sampler`, time-major: ``take(k)`` returns ``(k, n_inputs)``."""
        take = self.sampler(n_inputs, n_samples, dt, rng)
        return lambda k: np.ascontiguousarray(np.asarray(take(k), dtype=np.float64).T)

    def streams_samples(self) -> bool:
        """True if :meth:`sampler` needs memory independent of the horizon."""
        return self.streams or type(self).samples is Watermark.samples

    @property
    def random_start(self) -> bool:
        """True if each run draws the start of theta from its own generator (``rng`` of
        :meth:`states`); the anchors are then integrated per run, not once per call."""
        return False

    def states(
        self, n_samples: int, dt: float, rng: np.random.Generator | None = None
    ) -> FloatArray:
        """theta at the sample times, ``(n_states, n_samples)``; the loop restarts from them.

        ``rng`` is the run's generator for a random start (see :attr:`random_start`);
        watermarks with a fixed start ignore it.
        """
        return np.zeros((0, n_samples))

    def anchor_sampler(
        self, n_samples: int, dt: float, rng: np.random.Generator | None = None
    ) -> WatermarkSampler:
        """The columns of :meth:`states` block by block (``take(k)`` -> ``(n_states, k)``)."""
        values = self.states(n_samples, dt, rng)
        pos = 0

        def take(k: int) -> FloatArray:
            nonlocal pos
            pos += k
            return values[:, pos - k : pos]

        return take

    def check(self, n_inputs: int, dt: float) -> None:  # noqa: B027 - optional hook
        """Raise :class:`~wmcasadi.InvalidInputError` if unusable with m inputs and step dt."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description stored in a result's settings."""
        return {"kind": type(self).__name__, "name": self.name}


class SampledWatermark(Watermark, ABC):
    """A watermark that is constant over each sample step; implement :meth:`samples`."""

    @abstractmethod
    def samples(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> FloatArray:
        """Per-step samples, shape ``(n_inputs, n_samples)``; sample k is held on [t_k, t_k+1)."""


class DynamicWatermark(Watermark, ABC):
    """A watermark generated by an autonomous system integrated with the loop."""

    @property
    @abstractmethod
    def n_states(self) -> int:
        """Number of internal states."""

    @abstractmethod
    def initial_state(self) -> FloatArray:
        """theta(0)."""

    @abstractmethod
    def rhs(self, theta: ca.SX) -> ca.SX:
        """theta' as an SX of theta."""

    @abstractmethod
    def output(self, theta: ca.SX, sample: ca.SX) -> ca.SX:
        """xi as an SX of theta (the sample is zero for dynamic watermarks)."""

    #: ``||theta||`` above which the generator is declared divergent.
    divergence_bound: float = float("inf")

    def states(
        self, n_samples: int, dt: float, rng: np.random.Generator | None = None
    ) -> FloatArray:
        """theta on the sample grid, ``(n_states, n_samples)``: the loop's anchors."""
        return self.anchor_sampler(n_samples, dt, rng)(n_samples)

    def anchor_sampler(
        self, n_samples: int, dt: float, rng: np.random.Generator | None = None
    ) -> WatermarkSampler:
        """The anchors of :meth:`states` block by block, integrated as they are needed.

        The generator is integrated alone by fixed-step RK4 on the sample grid (steps of at
        most 0.01 s, compiled to C; ``signals/_generator.py`` states its accuracy),
        :data:`ANCHOR_SEGMENT` samples at a time, so memory stays bounded.  This start is
        :meth:`initial_state` (``rng`` is ignored here; see ``ChaoticWatermark``).
        """
        check_positive("dt", dt)
        return AnchorStream(self, int(n_samples), float(dt)).take

    def trajectory(self, t_final: float, dt: float = 0.01) -> tuple[FloatArray, FloatArray]:
        """Integrate the generator alone (fixed-step RK4, as the loop's anchors).

        The loop restarts theta from these values at every step: a chaotic generator
        amplifies any integration error exponentially, so its trajectory is computed once,
        alone, as one well-defined orbit shared by every integrator of the loop.

        Returns
        -------
        t : ndarray, shape (n_times,)
        theta : ndarray, shape (n_theta, n_times)
            Time-last.

        Raises
        ------
        SimulationError
            If ``||theta||`` exceeds ``divergence_bound`` (the start is outside the basin of
            the attractor); the message gives the time of divergence.
        """
        check_positive("dt", dt)
        check_positive("t_final", t_final, strict=False)
        n_times = int(round(t_final / dt)) + 1
        t = np.arange(n_times, dtype=np.float64) * dt
        return t, self.states(n_times, dt)


@dataclass(frozen=True, eq=False)
class NoWatermark(Watermark):
    """xi = 0: the innovation-only detector of Section IV (Proposition 1)."""

    name: str = "none"


class _HeldStream:
    """Values drawn once per period (``draw(n_periods)`` -> ``(n_periods, m)``, time-major),
    each held over ``steps`` samples, handed out block by block.

    Periods are drawn lazily, as the blocks reach them; since the generators' draws are
    time-major rows, the values are those of one ``draw`` of all periods at once.
    """

    def __init__(self, draw: Callable[[int], FloatArray], steps: int, n_inputs: int) -> None:
        self._draw, self._steps = draw, steps
        self._pos = 0  # next sample index
        self._first = 0  # period of row 0 of self._values
        self._values = np.zeros((0, n_inputs))

    def rows(self, k: int) -> FloatArray:
        """The next ``k`` samples, ``(k, m)``."""
        start, stop = self._pos, self._pos + k
        if k == 0:
            return self._values[:0]
        p0, p1 = start // self._steps, (stop - 1) // self._steps  # first and last period
        missing = p1 + 1 - (self._first + self._values.shape[0])
        if missing > 0:
            self._values = np.vstack([self._values, self._draw(missing)])
        # each period's row repeated over its samples (one pass, no index array)
        held = np.repeat(self._values[p0 - self._first : p1 + 1 - self._first], self._steps, 0)
        out = held[start - p0 * self._steps : stop - p0 * self._steps]
        # keep only the period still open at the end of this block
        self._values, self._first = self._values[p1 - self._first :], p1
        self._pos = stop
        return out

    def take(self, k: int) -> FloatArray:
        """The next ``k`` samples, ``(m, k)``."""
        return self.rows(k).T


def _period_steps(period: float, dt: float, who: str) -> int:
    ratio = period / dt
    steps = int(round(ratio))
    if steps < 1 or abs(ratio - steps) > 1e-9 * max(1.0, ratio):
        raise InvalidInputError(
            f"{who}: period={period} must be a positive integer multiple of dt={dt} "
            f"(period/dt = {ratio:.6g}); choose a period such as {max(steps, 1) * dt:g}"
        )
    return steps


class _HeldWatermark(SampledWatermark):
    """A sampled watermark whose values are drawn once per period and held (the draws of
    :meth:`_stream`), handed out as blocks."""

    def _stream(self, n_inputs: int, dt: float, rng: np.random.Generator) -> _HeldStream:
        raise NotImplementedError

    def samples(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> FloatArray:
        """The draws of every period, held over ``period/dt`` steps."""
        return self.sampler(n_inputs, n_samples, dt, rng)(n_samples)

    def sampler(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> WatermarkSampler:
        """The samples of :meth:`samples`, block by block (drawn period by period)."""
        return self._stream(n_inputs, dt, rng).take

    def rows_sampler(
        self, n_inputs: int, n_samples: int, dt: float, rng: np.random.Generator
    ) -> WatermarkSampler:
        """:meth:`sampler`'s values time-major, ``(k, n_inputs)``."""
        return self._stream(n_inputs, dt, rng).rows


@dataclass(frozen=True, eq=False)
class BernoulliWatermark(_HeldWatermark):
    r"""Bernoulli watermark (paper eq. bern_water).

    On each period ``[t_i, t_i + period)`` every channel is :math:`\pm 1/\sqrt{m}` with a
    fair coin, independently across channels and periods, so ``||xi||^2 = 1`` exactly.

    Parameters
    ----------
    period : float
        delta_t of the paper (0.1 s in Section VII); a multiple of the loop's dt.
    name : str
        Label.
    """

    period: float = 0.1
    name: str = "bernoulli"
    streams: ClassVar[bool] = True

    def __post_init__(self) -> None:
        check_positive("period", self.period)

    def check(self, n_inputs: int, dt: float) -> None:
        """Check that the period is a multiple of dt."""
        _period_steps(self.period, dt, "BernoulliWatermark")

    def _stream(self, n_inputs: int, dt: float, rng: np.random.Generator) -> _HeldStream:
        """Fair-coin signs drawn period by period, held over ``period/dt`` steps."""
        steps = _period_steps(self.period, dt, "BernoulliWatermark")

        def draw(n_periods: int) -> FloatArray:
            coins = rng.integers(0, 2, size=(n_periods, n_inputs))  # time-major
            return (2.0 * coins - 1.0) / np.sqrt(n_inputs)

        return _HeldStream(draw, steps, n_inputs)

    def to_dict(self) -> dict[str, Any]:
        """Kind, name and period."""
        return {**super().to_dict(), "period": self.period}


@dataclass(frozen=True, eq=False)
class GaussianWatermark(_HeldWatermark):
    """I.i.d. Gaussian watermark xi ~ N(0, I/m), the classical linear-systems baseline.

    The power bound holds in expectation only (E||xi||^2 = 1), not pathwise.

    Parameters
    ----------
    period : float or None
        Hold time of each draw; ``None`` draws once per sample step dt.
    name : str
        Label.
    """

    period: float | None = None
    name: str = "gaussian"
    streams: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if self.period is not None:
            check_positive("period", self.period)

    def check(self, n_inputs: int, dt: float) -> None:
        """Check that the period (if any) is a multiple of dt."""
        if self.period is not None:
            _period_steps(self.period, dt, "GaussianWatermark")

    def _stream(self, n_inputs: int, dt: float, rng: np.random.Generator) -> _HeldStream:
        """Standard normal draws scaled by 1/sqrt(m), held over ``period/dt`` steps."""
        steps = 1 if self.period is None else _period_steps(self.period, dt, "GaussianWatermark")

        def draw(n_periods: int) -> FloatArray:
            return rng.standard_normal((n_periods, n_inputs)) / np.sqrt(n_inputs)  # time-major

        return _HeldStream(draw, steps, n_inputs)

    def to_dict(self) -> dict[str, Any]:
        """Kind, name and period."""
        return {**super().to_dict(), "period": self.period}
