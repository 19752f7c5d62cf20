"""Ready-made plants: the paper's robot, a linear plant, a 3-state example, and a catalogue.

The catalogue (:func:`catalogue`, defined in :mod:`._literature`) holds five plants from the
literature, each as a :class:`PlantSetup`: the plant in coordinates shifted to its operating
point, a finite state box, a sample period, the time unit and the source.
"""

from __future__ import annotations

import warnings
from typing import Any

import casadi as ca
import numpy as np

from .._validation import check_int
from ._literature import BALL_AND_BEAM_PARAMETERS as BALL_AND_BEAM_PARAMETERS
from ._literature import CSTR_PARAMETERS as CSTR_PARAMETERS
from ._literature import TANK_PARAMETERS as TANK_PARAMETERS
from ._literature import PlantSetup as PlantSetup
from ._literature import ball_and_beam as ball_and_beam
from ._literature import catalogue as catalogue
from ._literature import cstr as cstr
from ._literature import duffing as duffing
from ._literature import quadruple_tank as quadruple_tank
from ._literature import van_der_pol as van_der_pol
from .plant import Plant

__all__ = [
    "single_link_robot",
    "linear_plant",
    "three_state_example",
    "tank_chain",
    "PlantSetup",
    "van_der_pol",
    "duffing",
    "cstr",
    "quadruple_tank",
    "ball_and_beam",
    "catalogue",
]

#: Parameters of the flexible-joint robot (paper Sec. VII, Isidori [Sec. 4.10]).
ROBOT_PARAMETERS: dict[str, float] = {
    "k": 0.4,
    "m": 0.1,
    "g": 9.81,
    "d": 0.1,
    "b": 2.0,
    "F1": 0.1,
    "F2": 0.7,
    "J1": 0.15,
    "J2": 0.2,
}


def single_link_robot(**overrides: float) -> Plant:
    """The paper's flexible-joint single-link robot (Section VII).

    States are link angle and rate, motor angle and rate; B = e4, C = e1' and
    D = 1 (ERRATA 1: the printed ``D = [1 0 0 0]^T`` has the wrong shape).

    Parameters
    ----------
    **overrides : float
        Replace any of ``k, m, g, d, b, F1, F2, J1, J2``.
    """
    unknown = set(overrides) - set(ROBOT_PARAMETERS)
    if unknown:
        raise TypeError(f"unrecognized robot parameter(s) {sorted(unknown)}")
    values = {**ROBOT_PARAMETERS, **overrides}
    sym = {k: ca.SX.sym(k) for k in values}
    k, m, g, d, b = sym["k"], sym["m"], sym["g"], sym["d"], sym["b"]
    F1, F2, J1, J2 = sym["F1"], sym["F2"], sym["J1"], sym["J2"]
    x = ca.SX.sym("x", 4)
    f = ca.vertcat(
        x[1],
        -k / J2 * x[0] - m * g * d / J2 * ca.cos(x[0]) - F2 / J2 * x[1] + k / (J2 * b) * x[2],
        x[3],
        k / (J1 * b) * x[0] - k / (J2 * b**2) * x[2] - F1 / J1 * x[3],
    )
    with warnings.catch_warnings():
        # f(0) = (0, -m g d / J2, 0, 0): gravity; the paper's f(0) = 0 assumption is not needed.
        warnings.simplefilter("ignore", UserWarning)
        plant = Plant(
            x,
            f,
            B=[[0.0], [0.0], [0.0], [1.0]],
            C=[[1.0, 0.0, 0.0, 0.0]],
            D=[[1.0]],
            parameters=values,
            state_names=("q1", "dq1", "q2", "dq2"),
            input_names=("tau",),
            output_names=("q1",),
            name="single_link_robot",
        )
    return plant


def linear_plant(A: Any, B: Any, C: Any, D: Any, *, name: str = "linear") -> Plant:
    """A linear plant x' = A x + B u, y = C x + D u as a :class:`Plant` (A_x = A)."""
    A_ = np.asarray(A, dtype=np.float64)
    A_ = A_.reshape(1, 1) if A_.ndim == 0 else A_
    n = A_.shape[0]
    x = ca.SX.sym("x", n)
    return Plant(x, ca.mtimes(ca.DM(A_), x), B, C, D, name=name)


def tank_chain(k: int) -> Plant:
    """``k`` stages in series, one tanh each: a plant whose polytope has ``2^k`` vertices.

    ``x0' = -1.5 x0 + 0.5 tanh(x0) + u``, ``xi' = -1.5 xi + 0.5 tanh(xi) + x(i-1)``,
    ``y = 0.5 x(k-1) + u``. Each stage's ``tanh(xi)^2`` is one scheduling parameter on all of
    R^k, so the vertex count is set by ``k`` alone: the plant of the LMI-scale benchmark
    (``benchmarks/bench_lmi.py``, ``docs/lmi_scale.md``) and its tests.
    """
    k = check_int("k", k)
    x = ca.SX.sym("x", k)
    f = [-1.5 * x[0] + 0.5 * ca.tanh(x[0])]
    f += [-1.5 * x[i] + 0.5 * ca.tanh(x[i]) + x[i - 1] for i in range(1, k)]
    B = np.zeros((k, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, k))
    C[0, -1] = 0.5
    return Plant(x, ca.vertcat(*f), B=B, C=C, D=[[1.0]], name=f"tank_chain_{k}")


def three_state_example() -> Plant:
    """A 3-state plant with three scheduling parameters, unstable in open loop.

    ``x1' = x2``, ``x2' = x1 - 0.5 x2 + 0.5 sin(x1) - 0.1 x1^3 + x3 + u``,
    ``x3' = -x3 + 0.5 tanh(x2)``, ``y = 3 x1 + 2 x2 + u``.  A_x depends on cos(x1), x1^2
    (needs a finite box on x1) and tanh(x2)^2. The output weights make the zero dynamics
    ``A_x - B D^{-1} C`` Hurwitz at every vertex of ``|x1| <= 2``, which the detection
    certificate needs whatever K, L, G are (``docs/codesign.md``).
    """
    x = ca.SX.sym("x", 3)
    f = ca.vertcat(
        x[1],
        x[0] - 0.5 * x[1] + 0.5 * ca.sin(x[0]) - 0.1 * x[0] ** 3 + x[2],
        -x[2] + 0.5 * ca.tanh(x[1]),
    )
    return Plant(
        x,
        f,
        B=[[0.0], [1.0], [0.0]],
        C=[[3.0, 2.0, 0.0]],
        D=[[1.0]],
        name="three_state_example",
    )
