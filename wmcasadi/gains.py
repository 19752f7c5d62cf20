"""Controller, observer and watermark gains (K, L, G) as one serialisable value."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._validation import FloatArray, as_matrix
from .exceptions import FileFormatError

__all__ = ["Gains"]


@dataclass(frozen=True, eq=False)
class Gains:
    """Gains of the loop u = -K xhat + G xi with observer gain L.

    Parameters
    ----------
    K : array_like, shape (m, n)
        State-feedback gain, kappa(xhat) = -K xhat.
    L : array_like, shape (n, p)
        Observer gain (paper eq. observer).
    G : array_like, shape (m, m)
        Watermark gain, v = G xi (paper eq. watermark).
    name : str
        Label used in tables and plots.
    """

    K: FloatArray
    L: FloatArray
    G: FloatArray
    name: str = "gains"

    def __post_init__(self) -> None:
        K = as_matrix("K", self.K, (None, None))
        m, n = K.shape
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "L", as_matrix("L", self.L, (n, None)))
        object.__setattr__(self, "G", as_matrix("G", self.G, (m, m)))

    @property
    def n_states(self) -> int:
        """Number of states n (columns of K)."""
        return int(self.K.shape[1])

    def check_plant(self, n_states: int, n_inputs: int, n_outputs: int) -> None:
        """Raise :class:`~wmcasadi.DimensionError` unless the gains fit a plant of these sizes."""
        as_matrix("K", self.K, (n_inputs, n_states))
        as_matrix("L", self.L, (n_states, n_outputs))
        as_matrix("G", self.G, (n_inputs, n_inputs))

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON representation (lists of floats)."""
        return {
            "kind": "wmcasadi.Gains",
            "name": self.name,
            "K": self.K.tolist(),
            "L": self.L.tolist(),
            "G": self.G.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Any) -> Gains:
        """Inverse of :meth:`to_dict`; also accepts a design file's ``{"gains": {...}}``."""
        if isinstance(data, dict) and "gains" in data and isinstance(data["gains"], dict):
            data = data["gains"]
        if not isinstance(data, dict) or not {"K", "L", "G"} <= set(data):
            raise FileFormatError("a gains record needs the keys 'K', 'L' and 'G'")
        try:
            return cls(
                np.asarray(data["K"], dtype=float),
                np.asarray(data["L"], dtype=float),
                np.asarray(data["G"], dtype=float),
                name=str(data.get("name", "gains")),
            )
        except (TypeError, ValueError) as exc:
            raise FileFormatError(f"malformed gains record: {exc}") from exc

    def save(self, path: str | Path) -> None:
        """Write the gains as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2))

    @classmethod
    def load(cls, path: str | Path) -> Gains:
        """Read gains from a JSON file written by :meth:`save` or by a design result."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise FileFormatError(f"cannot read gains from {path}: {exc}") from exc
        return cls.from_dict(data)
