"""The Jacobian polytope: a differential parameter-varying inclusion of A_x over a state box.

The paper (Remark after Proposition 4) makes the state-dependent LMIs finite by convexifying
the variation of ``A_x``, the differential parameter-varying inclusion of Verhoek et al.
(Sec. 4.5). :class:`JacobianPolytope` writes ``A_x(x) = A0 + sum_k theta_k(x) A_k`` exactly,
bounds every ``theta_k`` rigorously on the box (:func:`wmcasadi.intervals.enclose`) and
returns the ``2^k`` vertices ``A0 + sum_k (lo_k or hi_k) A_k``. See docs/polytope.md.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import (
    FloatArray,
    as_matrix,
    check_bool,
    check_int,
    check_positive,
    check_seed,
)
from ..exceptions import InvalidInputError
from ._affine import affine_decomposition
from ._intervals import as_box
from ._sampling import sample_box
from ._scheduling import (
    SchedulingParameter,
    apparent_pairs,
    fmt,
    parameter_table,
    scheduling_parameter,
)
from .plant import Plant

__all__ = ["JacobianPolytope"]

_LP_FEASTOL = 1e-10  # HiGHS primal feasibility tolerance (its smallest allowed value)


@dataclass(frozen=True, slots=True, eq=False)
class JacobianPolytope:
    r"""Polytope of matrices containing the exact Jacobian ``A_x(x)`` for every ``x`` in a box.

    ``A_x(x) = A0 + sum_k theta_k(x) A_k`` holds exactly (a structural decomposition of the
    CasADi Jacobian; two atoms share a ``theta_k`` only when they are proven proportional on
    the expression graph), and each ``theta_k`` is bounded by interval arithmetic, so the convex
    hull of the ``2^k`` :attr:`vertices` contains ``A_x(x)`` on the whole box. This is the
    differential parameter-varying inclusion of the paper's Remark after Proposition 4
    (Verhoek et al., Sec. 4.5) that turns the state-dependent LMIs into vertex LMIs. Build
    it with :meth:`from_box`; a linear plant gives ``k = 0`` and the single vertex ``A0``.

    Attributes
    ----------
    plant : Plant
        The plant whose Jacobian is bounded.
    lower, upper : ndarray, shape (n,)
        The state box; entries may be ``-inf`` / ``+inf``.
    A0 : ndarray, shape (n, n)
        Constant part of ``A_x``.
    directions : tuple of ndarray, shape (n, n)
        ``A_k``, one per scheduling parameter.
    parameters : tuple of SchedulingParameter
        ``theta_k`` with their bounds and tightness report.
    vertices : tuple of ndarray, shape (n, n)
        ``A0 + sum_k (lower_k or upper_k) A_k``, in ``itertools.product`` order over the
        pairs ``(lower_k, upper_k)``: parameter 0 varies slowest.
    n_samples : int
        Number of states sampled for the tightness report.
    seed : int or None
        Seed of the sampling (the tightness report only: no sample decides a bound).
    apparent_pairs : tuple of (int, int, float)
        ``(k, l, r)``: ``theta_l = r theta_k`` at every sample of the report, but not proven,
        so the two stay separate parameters (report only).
    """

    plant: Plant
    lower: FloatArray
    upper: FloatArray
    A0: FloatArray
    directions: tuple[FloatArray, ...]
    parameters: tuple[SchedulingParameter, ...]
    vertices: tuple[FloatArray, ...]
    n_samples: int = 0
    seed: int | None = None
    apparent_pairs: tuple[tuple[int, int, float], ...] = ()

    def __post_init__(self) -> None:
        n = self.plant.n_states
        if len(self.directions) != len(self.parameters) or not self.vertices:
            raise InvalidInputError("need one direction per parameter and at least one vertex")
        # Read-only copies: the polytope is a value, and the LMI code shares these arrays.
        for name in ("lower", "upper", "A0"):
            arr = np.array(getattr(self, name), dtype=np.float64)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("directions", "vertices"):
            mats = tuple(as_matrix(name, M, (n, n)) for M in getattr(self, name))
            for M in mats:
                M.setflags(write=False)
            object.__setattr__(self, name, mats)

    # --------------------------------------------------------------- building
    @classmethod
    def from_box(
        cls,
        plant: Plant,
        lower: Any,
        upper: Any,
        *,
        n_samples: int = 2000,
        seed: int | None = 0,
        max_vertices: int = 4096,
        warn_vertices: int = 256,
        refine: bool = True,
    ) -> JacobianPolytope:
        """Bound the Jacobian of ``plant`` on the box ``lower <= x <= upper``.

        Parameters
        ----------
        plant : Plant
            The plant; its exact symbolic Jacobian is decomposed.
        lower, upper : array_like, shape (n,) or scalar
            Box bounds (a scalar applies to every state); ``-inf`` / ``+inf`` are allowed
            where no entry of ``A_x`` needs a bound on that state (e.g. sin, cos, tanh).
        n_samples : int, optional
            States sampled for the tightness report (default 2000).
        seed : int or None, optional
            Seed of the sampling (default 0).
        max_vertices, warn_vertices : int, optional
            Refuse more than ``max_vertices`` (default 4096) vertices and warn above
            ``warn_vertices`` (default 256).
        refine : bool, optional
            Widen the sampled ranges by local optimisation (default True); otherwise the
            refined ranges equal the sampled ones.

        Returns
        -------
        JacobianPolytope

        Raises
        ------
        UnboundedJacobianError
            A term of ``A_x[i, j]`` has no finite bound on the box; the message names the
            entry, its expression, the box and the states that need finite bounds.
        DimensionError
            ``lower`` or ``upper`` has the wrong length.
        InvalidInputError
            NaN bounds, ``lower > upper``, bad options, or more than ``max_vertices``.

        Warns
        -----
        UserWarning
            If the polytope has more than ``warn_vertices`` vertices.
        """
        if not isinstance(plant, Plant):
            raise InvalidInputError(f"plant must be a wmcasadi.Plant; got {type(plant).__name__}")
        n = plant.n_states
        lo, hi = as_box(lower, upper, n)
        n_samples = check_int("n_samples", n_samples)
        max_vertices = check_int("max_vertices", max_vertices)
        warn_vertices = check_int("warn_vertices", warn_vertices)
        if seed is not None:
            seed = check_seed(seed)
        refine = check_bool("refine", refine)
        A0, terms = affine_decomposition(plant, lo, hi)
        k = len(terms)
        if 2**k > max_vertices:
            raise InvalidInputError(
                f"A_x of {plant.name} has {k} scheduling parameters, i.e. {2**k} vertices, more "
                f"than max_vertices={max_vertices}; shrink the box so fewer terms vary, or "
                "raise max_vertices (every LMI is imposed at each vertex)"
            )
        if 2**k > warn_vertices:
            warnings.warn(
                f"the Jacobian polytope of {plant.name} has {2**k} vertices ({k} parameters); "
                "every LMI is imposed at each vertex; shrink the box so fewer terms vary, "
                "or raise warn_vertices to silence this",
                UserWarning,
                stacklevel=2,
            )
        X = sample_box(lo, hi, n_samples, np.random.default_rng(seed))  # the report only
        params = tuple(
            scheduling_parameter(k, term, X, lo, hi, refine) for k, term in enumerate(terms)
        )
        directions = tuple(term.direction for term in terms)
        vertices = tuple(
            A0 + sum((c * D for c, D in zip(choice, directions, strict=True)), np.zeros((n, n)))
            for choice in itertools.product(*[(p.lower, p.upper) for p in params])
        )
        apparent = apparent_pairs(terms, X)
        return cls(plant, lo, hi, A0, directions, params, vertices, n_samples, seed, apparent)

    # ------------------------------------------------------------------ queries
    @property
    def n_vertices(self) -> int:
        """Number of vertices, ``2^k``."""
        return len(self.vertices)

    @property
    def n_parameters(self) -> int:
        """Number of scheduling parameters ``k``."""
        return len(self.parameters)

    def contains_jacobian(self, A: Any, *, tol: float = 1e-9) -> bool:
        """Whether ``A`` lies in the convex hull of the vertices.

        Solves the LP ``sum_v lam_v V_v = A, lam >= 0, sum lam = 1`` with HiGHS and
        re-checks the returned weights. Entry ``(i, j)`` may miss by ``tol * s_ij`` with
        ``s_ij = max(1, |A_ij|, max_v |V_v[i, j]|)``: relative to the entry's own magnitude
        on the vertices and in ``A`` (each LP row is divided by ``s_ij``), so an entry that
        spans ``[0.37, 2.7e43]`` (``exp`` on ``[-1, 100]``) is judged at its scale, and one
        that stays near 1 at its own.

        Parameters
        ----------
        A : array_like, shape (n, n)
            A finite matrix, e.g. ``plant.jacobian(x)``.
        tol : float, optional
            Entry-wise tolerance, relative to ``s_ij`` (default 1e-9).

        Returns
        -------
        bool
            True if some convex combination of the vertices matches ``A`` within ``tol``.

        Raises
        ------
        DimensionError
            If ``A`` is not ``(n, n)``.
        InvalidInputError
            If ``A`` is not finite or ``tol`` is negative.
        """
        n = self.plant.n_states
        a = as_matrix("A", A, (n, n)).reshape(-1)
        tol = check_positive("tol", tol, strict=False)
        V = np.stack(self.vertices).reshape(self.n_vertices, -1).T  # (n*n, n_vertices)
        scale = np.maximum(1.0, np.maximum(np.abs(a), np.abs(V).max(axis=1)))
        varies = np.ptp(V, axis=1) > 0
        if np.any(np.abs(V[~varies, 0] - a[~varies]) > tol * scale[~varies]):
            return False  # an entry that is the same at every vertex must match it
        V, a, scale = V[varies], a[varies], scale[varies]
        if a.size == 0:
            return True
        from scipy.optimize import linprog  # imported on use: 0.3 s a simulation does not need

        Vs, as_ = V / scale[:, None], a / scale  # rows of magnitude <= 1 for HiGHS
        res = linprog(
            np.zeros(self.n_vertices),
            A_ub=np.vstack([Vs, -Vs]),
            b_ub=np.concatenate([as_ + tol, tol - as_]),
            A_eq=np.ones((1, self.n_vertices)),
            b_eq=[1.0],
            bounds=(0, None),
            method="highs",
            options={"primal_feasibility_tolerance": _LP_FEASTOL},
        )
        if res.status != 0:
            return False
        lam = np.clip(res.x, 0.0, None)
        miss = np.abs(V @ (lam / lam.sum()) - a)  # re-checked in the original units
        return bool(np.all(miss <= (tol + 10 * _LP_FEASTOL) * scale))

    def sample_states(self, n_samples: int, rng: np.random.Generator | int | None) -> FloatArray:
        """Random states in the box, shape ``(n_samples, n)``.

        Uniform on finite bounds. Where a bound is infinite each coordinate is drawn, with
        probability 1/2 each, on a wide (``WIDE_RANGE = 1e3``) or a narrow
        (``NARROW_RANGE = 10``) finite range, ``[-r, r]`` when both bounds are infinite and
        ``[lo, lo + 2r]`` or ``[hi - 2r, hi]`` when one is.

        Parameters
        ----------
        n_samples : int
            Number of states.
        rng : numpy.random.Generator or int or None
            Generator (or seed) of the draw.

        Returns
        -------
        ndarray, shape (n_samples, n)
            Finite states, e.g. for ``plant.jacobians`` in a sampled check of a certificate.
        """
        return sample_box(self.lower, self.upper, check_int("n_samples", n_samples), rng)

    def summary(self) -> str:
        """A table of the scheduling parameters, their bounds and tightness.

        Below it: the atoms merged into a parameter (each proven a constant multiple of it)
        and the pairs of parameters kept separate although they look proportional on the
        samples (:attr:`apparent_pairs`).
        """
        names = self.plant.state_names
        box = ", ".join(
            f"{names[i]} ({self.plant.x[i].name()}) in [{fmt(a)}, {fmt(b)}]"
            for i, (a, b) in enumerate(zip(self.lower, self.upper, strict=True))
        )
        lines = [
            f"JacobianPolytope of {self.plant.name}: {self.plant.n_states} states, "
            f"{self.n_parameters} scheduling parameter(s), {self.n_vertices} vertices",
            f"box: {box}",
        ]
        if not self.parameters:
            return "\n".join([*lines, "A_x is constant: the single vertex is A0"])
        lines += parameter_table(self.parameters, self.apparent_pairs, self.n_samples)
        return "\n".join(line.rstrip() for line in lines)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description; non-finite numbers become ``"inf"``, ``"-inf"``, ``"nan"``."""
        return {
            "plant": self.plant.name,
            "state_names": list(self.plant.state_names),
            "lower": [_json(v) for v in self.lower],
            "upper": [_json(v) for v in self.upper],
            "A0": self.A0.tolist(),
            "directions": [D.tolist() for D in self.directions],
            "parameters": [
                {
                    "index": p.index,
                    "expression": p.expression,
                    "entries": [[i, j, c] for i, j, c in p.entries],
                    **{
                        f: _json(getattr(p, f))
                        for f in ("lower", "upper", "sampled_lower", "sampled_upper")
                        + ("refined_lower", "refined_upper", "tightness")
                    },
                    "merged": [[e, r] for e, r in p.merged],
                }
                for p in self.parameters
            ],
            "n_vertices": self.n_vertices,
            "vertices": [V.tolist() for V in self.vertices],
            "n_samples": self.n_samples,
            "seed": self.seed,
            "apparent_pairs": [[k, m, r] for k, m, r in self.apparent_pairs],
        }

    def __repr__(self) -> str:
        return (
            f"JacobianPolytope(plant={self.plant.name!r}, n_parameters={self.n_parameters}, "
            f"n_vertices={self.n_vertices})"
        )


# ---------------------------------------------------------------------- helpers
def _json(v: float) -> float | str:
    return float(v) if np.isfinite(v) else str(float(v))
