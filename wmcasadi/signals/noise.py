r"""Bounded process and measurement noise omega, nu (paper eq. plant).

Noise is piecewise constant: sample k is held on the sample step ``[t_k, t_k+1)``.  The
default :class:`UniformNoise` draws every component independently and uniformly in
``[-w_max, w_max]`` (process) and ``[-v_max, v_max]`` (measurement).  The paper bounds the
*Euclidean* norm, ``||omega(t)|| <= omega_bar``; per-component bounds give
``omega_bar = sqrt(sum_i w_max_i^2)`` (``sqrt(n) w_max`` for a scalar bound), which is what
:meth:`UniformNoise.euclidean_bounds` returns and what the theoretical threshold must use.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .._validation import FloatArray, as_vector, check_finite
from ..exceptions import DimensionError, InvalidInputError

__all__ = ["Noise", "NoNoise", "UniformNoise", "NoiseSequence", "NoiseSampler"]

#: ``take(k)`` returns the next ``k`` samples ``(omega, nu)``, shapes ``(n, k)``, ``(p, k)``.
NoiseSampler = Callable[[int], tuple[FloatArray, FloatArray]]


class Noise(ABC):
    """Protocol of a noise model: per-step samples of omega ``(n, N)`` and nu ``(p, N)``.

    The simulation draws the samples block by block through :meth:`sampler`, so that a long
    run never holds all of them.  A subclass that only implements :meth:`sample` still works:
    its samples are then drawn at once (and counted so in the memory estimate).
    """

    #: True if :meth:`sampler` draws block by block (memory independent of the horizon).
    streams: ClassVar[bool] = False

    @abstractmethod
    def sample(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> tuple[FloatArray, FloatArray]:
        """Return ``(omega, nu)``, shapes ``(n_states, n_samples)``, ``(n_outputs, n_samples)``."""

    def sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> NoiseSampler:
        """Successive blocks of the ``n_samples`` samples that :meth:`sample` would return.

        ``take(k1)`` then ``take(k2)`` give columns ``[0, k1)`` and ``[k1, k1 + k2)`` of
        ``sample(n_states, n_outputs, n_samples, rng)``.  This default draws everything on
        the first call.
        """
        omega, nu = self.sample(n_states, n_outputs, n_samples, rng)
        pos = 0

        def take(k: int) -> tuple[FloatArray, FloatArray]:
            nonlocal pos
            pos += k
            return omega[:, pos - k : pos], nu[:, pos - k : pos]

        return take

    def rows_sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> Callable[[int], FloatArray]:
        """The samples of :meth:`sampler`, time-major: ``take(k)`` returns ``(k, n_states +
        n_outputs)``, one row ``(omega_k, nu_k)`` per step (the simulation's layout)."""
        take = self.sampler(n_states, n_outputs, n_samples, rng)

        def rows(k: int) -> FloatArray:
            omega, nu = take(k)
            out = np.empty((k, n_states + n_outputs))
            out[:, :n_states], out[:, n_states:] = omega.T, nu.T
            return out

        return rows

    def euclidean_bounds(self, n_states: int, n_outputs: int) -> tuple[float, float]:
        """Bounds (omega_bar, nu_bar) on ||omega(t)||, ||nu(t)|| (Euclidean norms)."""
        raise InvalidInputError(f"{type(self).__name__} has no known noise bound")

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description stored in a result's settings."""
        return {"kind": type(self).__name__}


@dataclass(frozen=True)
class NoNoise(Noise):
    """omega = 0, nu = 0."""

    streams: ClassVar[bool] = True

    def sample(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> tuple[FloatArray, FloatArray]:
        """Zeros."""
        return np.zeros((n_states, n_samples)), np.zeros((n_outputs, n_samples))

    def sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> NoiseSampler:
        """Zeros, block by block."""
        return lambda k: self.sample(n_states, n_outputs, k, rng)

    def euclidean_bounds(self, n_states: int, n_outputs: int) -> tuple[float, float]:
        """(0, 0)."""
        return 0.0, 0.0


def _bound_vector(name: str, value: Any, size: int) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    vec = np.full(size, float(arr)) if arr.ndim == 0 else as_vector(name, arr, size)
    if np.any(vec < 0) or not np.all(np.isfinite(vec)):
        raise InvalidInputError(f"{name} must be finite and >= 0; got {value!r}")
    return vec


def _symmetric(rng: np.random.Generator, shape: tuple[int, int]) -> FloatArray:
    """``rng.uniform(-1.0, 1.0, shape)`` bit for bit (numpy computes ``low + (high - low)
    * u`` from the same doubles u), in place: 0.19-0.23 ms against 0.26-0.29 ms per run
    of 10,001 samples of the robot (omega, nu)."""
    out = rng.random(shape)
    out *= 2.0
    out -= 1.0
    return out


@dataclass(frozen=True)
class UniformNoise(Noise):
    """Independent uniform noise per component and per sample step.

    Parameters
    ----------
    w_max : float or array_like, shape (n,)
        Process-noise bound per component: omega_i in [-w_max_i, w_max_i].
    v_max : float or array_like, shape (p,)
        Measurement-noise bound per component.
    """

    w_max: Any = 0.05
    v_max: Any = 0.05
    streams: ClassVar[bool] = True

    def __post_init__(self) -> None:
        for name in ("w_max", "v_max"):
            arr = as_vector(name, getattr(self, name), allow_inf=True)  # a real array, or why not
            if np.any(arr < 0) or not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"{name} must be finite and >= 0; got {arr!r}")

    def sample(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> tuple[FloatArray, FloatArray]:
        """Uniform draws, one row (omega_k, nu_k) per step: time-major, so the same seed gives
        the same noise on a common prefix whatever the horizon."""
        w = _bound_vector("w_max", self.w_max, n_states)
        v = _bound_vector("v_max", self.v_max, n_outputs)
        draws = _symmetric(rng, (n_samples, n_states + n_outputs)).T
        return draws[:n_states] * w[:, None], draws[n_states:] * v[:, None]

    def sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> NoiseSampler:
        """Block by block from the same generator: the draws are time-major rows, so
        consecutive blocks are the columns of one :meth:`sample` call."""
        w = _bound_vector("w_max", self.w_max, n_states)[:, None]
        v = _bound_vector("v_max", self.v_max, n_outputs)[:, None]

        def take(k: int) -> tuple[FloatArray, FloatArray]:
            draws = _symmetric(rng, (k, n_states + n_outputs)).T
            return draws[:n_states] * w, draws[n_states:] * v

        return take

    def rows_sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> Callable[[int], FloatArray]:
        """:meth:`sampler`'s values time-major in one pass: the draws are already rows."""
        w = _bound_vector("w_max", self.w_max, n_states)
        v = _bound_vector("v_max", self.v_max, n_outputs)
        scale = np.concatenate([w, v])

        def rows(k: int) -> FloatArray:
            out = _symmetric(rng, (k, n_states + n_outputs))
            out *= scale
            return out

        return rows

    def euclidean_bounds(self, n_states: int, n_outputs: int) -> tuple[float, float]:
        """``(||w_max||_2, ||v_max||_2)``: sqrt(n) w_max for a scalar bound."""
        w = _bound_vector("w_max", self.w_max, n_states)
        v = _bound_vector("v_max", self.v_max, n_outputs)
        return float(np.linalg.norm(w)), float(np.linalg.norm(v))

    def to_dict(self) -> dict[str, Any]:
        """Kind and bounds."""
        return {
            **super().to_dict(),
            "w_max": np.asarray(self.w_max, dtype=float).tolist(),
            "v_max": np.asarray(self.v_max, dtype=float).tolist(),
        }


@dataclass(frozen=True, eq=False)
class NoiseSequence(Noise):
    """User-supplied noise: column k is held on ``[t_k, t_k+1)``.

    Parameters
    ----------
    omega : array_like, shape (n, N)
        Process noise, time-last; ``N`` must cover the run (``t_final/dt + 1`` columns,
        the last one only enters the outputs reported at ``t_final``).  Extra columns are
        ignored.
    nu : array_like, shape (p, N)
        Measurement noise.
    """

    omega: FloatArray
    nu: FloatArray
    streams: ClassVar[bool] = True  # the sequences are already in memory; blocks are views

    def __post_init__(self) -> None:
        for name in ("omega", "nu"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.ndim == 1:
                arr = arr[None, :]
            if arr.ndim != 2:
                raise DimensionError(f"{name} must be 2-D (size, n_samples); got {arr.shape}")
            check_finite(name, arr)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def sample(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> tuple[FloatArray, FloatArray]:
        """The stored sequences, cut to ``n_samples`` columns."""
        self._check(n_states, n_outputs, n_samples)
        return self.omega[:, :n_samples].copy(), self.nu[:, :n_samples].copy()

    def sampler(
        self, n_states: int, n_outputs: int, n_samples: int, rng: np.random.Generator
    ) -> NoiseSampler:
        """Consecutive column blocks of the stored sequences (read-only views)."""
        self._check(n_states, n_outputs, n_samples)
        pos = 0

        def take(k: int) -> tuple[FloatArray, FloatArray]:
            nonlocal pos
            pos += k
            return self.omega[:, pos - k : pos], self.nu[:, pos - k : pos]

        return take

    def _check(self, n_states: int, n_outputs: int, n_samples: int) -> None:
        for name, arr, rows in (("omega", self.omega, n_states), ("nu", self.nu, n_outputs)):
            if arr.shape[0] != rows or arr.shape[1] < n_samples:
                raise DimensionError(
                    f"Incompatible dimensions of {name}: expected ({rows}, >= {n_samples}) "
                    f"but got {arr.shape}"
                )

    def euclidean_bounds(self, n_states: int, n_outputs: int) -> tuple[float, float]:
        """Largest Euclidean norm of a column of each sequence."""
        return (
            float(np.linalg.norm(self.omega, axis=0).max(initial=0.0)),
            float(np.linalg.norm(self.nu, axis=0).max(initial=0.0)),
        )
