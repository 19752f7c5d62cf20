"""One LMI imposed at every vertex of a polytope, as one batched cvxpy PSD constraint.

Every condition ``M(A) >= 0`` of the toolkit is affine in the Jacobian ``A`` (the certificate
matrices enter linearly, ``A`` multiplies them). The vertices of a Jacobian polytope of ``k``
scheduling parameters span an affine set of dimension ``r <= k``, so every vertex is an
affine combination ``A_v = sum_j lam_vj A_{a_j}`` (``sum_j lam_vj = 1``) of ``r + 1`` of them,
the anchors ``a_j`` (for a box of parameters, ``A_0`` and its ``k`` neighbours). Then

    ``M(A_v) = sum_j lam_vj M(A_{a_j})``,

and the ``2^k`` conditions become one ``(V, N, N)`` expression built from ``r + 1``
evaluations of ``M`` instead of ``V``: cvxpy canonicalises ``O(r)`` expression trees instead
of ``O(V)``. The solver still receives one PSD cone per vertex (a batched PSD constraint), so
the problem is the same; only the combination rounds (``~1e-16`` relative), and every
certificate is still checked by numpy at the exact vertices (:mod:`.verification`).

When that does not pay (few vertices, or ``r`` close to ``V``), the conditions are built one
per vertex, as before.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import cvxpy as cp
import numpy as np

from .._validation import FloatArray
from ._working_set import VertexCondition, mark

__all__ = ["VertexBasis", "vertex_psd", "vertex_psds"]

#: Relative size below which a vertex counts as in the affine span of the anchors so far.
RANK_TOL = 1e-10
#: Largest accepted reconstruction error of a vertex from the basis, relative to its norm.
RECON_TOL = 1e-13
#: A batched term costs cvxpy (its SCIPY backend, which handles the batch axis) several
#: per-vertex terms (its C++ backend); batch only when ``r + 1`` batched terms cost less than
#: ``V`` per-vertex ones at this ratio (benchmarks/bench_lmi.py, modes reuse and pervertex).
BATCH_COST = 4


class VertexBasis:
    """Every vertex as an affine combination ``A_v = sum_j lam[v, j] A_{anchor_j}`` (rows of
    ``lam`` sum to 1) of ``r + 1`` affinely independent vertices, the anchors.

    Parameters
    ----------
    vertices : sequence of (n, n) arrays
        The vertices (of the open or closed loop).
    """

    def __init__(self, vertices: Sequence[FloatArray] | FloatArray) -> None:
        Vs = np.asarray(vertices, dtype=np.float64)
        self.vertices = Vs
        D = (Vs - Vs[0]).reshape(len(Vs), -1)
        scale = max(1.0, float(np.abs(Vs).max()))
        anchors: list[int] = []
        Q = np.zeros((0, D.shape[1]))  # orthonormal basis of the anchors' differences
        for v in range(1, len(Vs)):  # greedy: the next vertex off the span so far
            res = D[v] - Q.T @ (Q @ D[v])
            if np.linalg.norm(res) > RANK_TOL * scale:
                anchors.append(v)
                Q = np.vstack([Q, res / np.linalg.norm(res)])
        self.anchors = (0, *anchors)
        if anchors:
            mu = np.linalg.lstsq(D[anchors].T, D.T, rcond=None)[0].T  # D_v = mu_v D[anchors]
        else:
            mu = np.zeros((len(Vs), 0))
        self.lam = np.hstack([1.0 - mu.sum(axis=1, keepdims=True), mu])
        recon = np.einsum("vj,jab->vab", self.lam, Vs[list(self.anchors)])
        self.exact = bool(np.abs(recon - Vs).max(initial=0.0) <= RECON_TOL * scale)

    @property
    def rank(self) -> int:
        """Dimension ``r`` of the affine span of the vertices."""
        return len(self.anchors) - 1

    @property
    def pays(self) -> bool:
        """Whether the batched form (``r + 1`` evaluations of ``M``, each dearer to
        canonicalise) is cheaper than one evaluation per vertex."""
        return self.exact and BATCH_COST * (self.rank + 1) < len(self.vertices)


def vertex_psd(
    build: Callable[[FloatArray], Any],
    vertices: Sequence[FloatArray] | FloatArray | VertexBasis,
    lower: Any = 0.0,
) -> list[Any]:
    """``build(A) >> lower`` at every vertex ``A``: one batched constraint when it pays.

    Parameters
    ----------
    build : callable
        ``A -> M(A)``, a square cvxpy expression affine in ``A`` (every condition of
        :mod:`.conditions` and of the design's convexified LMIs is).
    vertices : sequence of (n, n) arrays, or VertexBasis
        The vertices (a :class:`VertexBasis` of them, to decompose once for several LMIs).
    lower : float, ndarray or cvxpy expression
        Right-hand side (``margin * I``, or 0).

    Returns
    -------
    list of cvxpy constraints
        One ``(V, N, N)`` PSD constraint (``V`` cones), or ``V`` constraints.
    """
    vb = vertices if isinstance(vertices, VertexBasis) else VertexBasis(vertices)
    if not vb.pays:
        return [build(A) >> lower for A in vb.vertices]
    anchored = [build(vb.vertices[a]) for a in vb.anchors]
    con = _combination(vb.lam, anchored) >> lower

    def restrict(W: list[int]) -> list[Any]:
        if BATCH_COST * (vb.rank + 1) < len(W):
            return [_combination(vb.lam[W], anchored) >> lower]
        return [build(vb.vertices[v]) >> lower for v in W]

    # many vertices: solved by constraint generation over them (certify._working_set)
    return [mark(con, VertexCondition(con.args[0], restrict, vb.anchors))]


def _combination(lam: FloatArray, anchored: list[Any]) -> Any:
    """The ``(len(lam), N, N)`` expression ``sum_j lam[:, j] M(A_{a_j})``."""
    stack = cp.multiply(lam[:, 0].reshape(-1, 1, 1), anchored[0])
    for j in range(1, len(anchored)):
        stack = stack + cp.multiply(lam[:, j].reshape(-1, 1, 1), anchored[j])
    return stack


def vertex_psds(
    conditions: Sequence[tuple[Callable[[FloatArray], Any], Any]],
    vertices: Sequence[FloatArray] | FloatArray,
) -> list[Any]:
    """Several ``(build, lower)`` conditions at every vertex: one batched constraint each
    when it pays, else vertex by vertex with the conditions of one vertex together (the
    order of the unbatched problems, so their solves are unchanged)."""
    vb = VertexBasis(vertices)
    if vb.pays:
        return [c for build, lower in conditions for c in vertex_psd(build, vb, lower)]
    return [build(A) >> lower for A in vb.vertices for build, lower in conditions]
