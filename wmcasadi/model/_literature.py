"""Plants from the literature, each with its state box and sample period (a catalogue).

Each function returns a :class:`PlantSetup`: the plant in coordinates shifted to its
operating point (so ``f(0) = 0`` and ``u = 0`` there), a finite state box, a suggested
sample period, the time unit, the source and its parameter values. Re-exported by
:mod:`wmcasadi.model.plants`; ``docs/preflight.md`` lists what the preflight finds on each.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from .._validation import FloatArray, check_positive
from ..exceptions import InvalidInputError
from .plant import Plant
from .polytope import JacobianPolytope

__all__ = [
    "PlantSetup",
    "van_der_pol",
    "duffing",
    "cstr",
    "quadruple_tank",
    "ball_and_beam",
    "catalogue",
]


@dataclass(frozen=True, eq=False)
class PlantSetup:
    """A catalogue plant together with its state box and sample period.

    The plant is written in coordinates shifted to its operating point: the operating point
    is the origin, ``f(0) = 0`` as the paper assumes, and ``u = 0`` there.

    Attributes
    ----------
    plant : Plant
        The shifted plant ``x' = f(x) + B u, y = C x + D u``.
    lower, upper : ndarray, shape (n,)
        A finite state box around the origin, in the shifted coordinates. Every certificate
        holds only while the state stays in it.
    dt : float
        Suggested sample period of the loop, in :attr:`time_unit`.
    time_unit : str
        Unit of time of the model: ``"s"``, or the dimensionless unit of the source.
    operating_point : dict of str to float
        Original (unshifted) values of the states and inputs at the origin.
    parameters : dict of str to float
        Model parameters with the values of the source, and the added feedthrough ``d``.
    reference : str
        Where the model and its parameter values come from.
    """

    plant: Plant
    lower: FloatArray
    upper: FloatArray
    dt: float
    time_unit: str
    operating_point: Mapping[str, float]
    parameters: Mapping[str, float]
    reference: str

    def __post_init__(self) -> None:
        n = self.plant.n_states
        for name in ("lower", "upper"):
            arr = np.array(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.size != n or not np.all(np.isfinite(arr)):
                raise InvalidInputError(f"{name} of {self.plant.name} must be {n} finite bounds")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not np.all(self.lower < 0.0) or not np.all(self.upper > 0.0):
            raise InvalidInputError(f"the box of {self.plant.name} must contain the origin")
        check_positive("dt", self.dt)

    @property
    def name(self) -> str:
        """Name of the plant."""
        return self.plant.name

    def polytope(self, *, n_samples: int = 2000, seed: int | None = 0) -> JacobianPolytope:
        """The Jacobian polytope on the setup's box (:meth:`JacobianPolytope.from_box`)."""
        return JacobianPolytope.from_box(
            self.plant, self.lower, self.upper, n_samples=n_samples, seed=seed
        )


def _feedthrough(d: Any) -> float:
    if isinstance(d, bool) or not isinstance(d, int | float | np.number) or not np.isfinite(d):
        raise InvalidInputError(f"d (the feedthrough) must be a finite real number; got {d!r}")
    return float(d)


def van_der_pol(*, mu: float = 1.0, d: float = 0.1) -> PlantSetup:
    """Van der Pol oscillator with an input and a small feedthrough.

    ``x1' = x2``, ``x2' = mu (1 - x1^2) x2 - x1 + u``, ``y = x1 + x2 + d u``: van der Pol's
    oscillator (1926) in the form of Khalil, *Nonlinear Systems*, 3rd ed. (2002), Sec. 1.2.4,
    with ``mu = 1``. Time is dimensionless (the small-signal period is ``2 pi``). The origin
    is an unstable focus, eigenvalues ``(mu +- sqrt(mu^2 - 4)) / 2``, inside a stable limit
    cycle of period 6.6633 for ``mu = 1``.

    The output ``x1 + x2`` keeps the zero dynamics ``A_x - B D^-1 C`` Hurwitz on the box.
    With ``y = x1 + d u`` their trace is ``mu (1 - x1^2) > 0`` near the origin, and no K, L,
    G certifies detection (``docs/certificates.md``, Sec. 5). The box ``|x1|, |x2| <= 2``
    reaches the limit cycle's amplitude in ``x1`` (2.0). On it the Jacobian has two
    scheduling parameters, ``x1 x2`` and ``x1^2`` (4 vertices).
    """
    values = {"mu": check_positive("mu", mu), "d": _feedthrough(d)}
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(x[1], values["mu"] * (1 - x[0] ** 2) * x[1] - x[0])
    plant = Plant(
        x,
        f,
        B=[[0.0], [1.0]],
        C=[[1.0, 1.0]],
        D=[[values["d"]]],
        state_names=("x1", "x2"),
        input_names=("u",),
        output_names=("x1+x2",),
        name="van_der_pol",
    )
    return PlantSetup(
        plant,
        np.array([-2.0, -2.0]),
        np.array([2.0, 2.0]),
        0.01,
        "1 (dimensionless)",
        {"x1": 0.0, "x2": 0.0, "u": 0.0},
        values,
        "van der Pol (1926); Khalil, Nonlinear Systems, 3rd ed. (2002), Sec. 1.2.4",
    )


def duffing(*, delta: float = 0.25, d: float = 0.1) -> PlantSetup:
    """Double-well Duffing oscillator with an input and a small feedthrough.

    ``x1' = x2``, ``x2' = x1 - x1^3 - delta x2 + u``, ``y = x1 + x2 + d u``: the unforced
    double-well oscillator ``x'' + delta x' - x + x^3 = u`` of Holmes (1979, Phil. Trans.
    R. Soc. A 292, 419-448) and Guckenheimer & Holmes (1983), Sec. 2.2, with their damping
    ``delta = 0.25``. Time is dimensionless. The operating point is the saddle at the origin,
    between the wells ``x1 = +-1``. The saddle's eigenvalues are
    ``(-delta +- sqrt(delta^2 + 4)) / 2``; at a well ``s^2 + delta s + 2 = 0``. The box
    ``|x1| <= 1.5, |x2| <= 2`` holds both wells. On it the Jacobian has one scheduling
    parameter, ``x1^2`` (2 vertices). With the position output ``y = x1 + d u`` the zero
    dynamics are Hurwitz at both vertices but have no common quadratic storage on this box
    (their damping is only ``delta``), so no K, L, G certifies detection; the preflight
    says so. The output ``x1 + x2`` adds damping to them.
    """
    values = {"delta": check_positive("delta", delta), "d": _feedthrough(d)}
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(x[1], x[0] - x[0] ** 3 - values["delta"] * x[1])
    plant = Plant(
        x,
        f,
        B=[[0.0], [1.0]],
        C=[[1.0, 1.0]],
        D=[[values["d"]]],
        state_names=("x1", "x2"),
        input_names=("u",),
        output_names=("x1+x2",),
        name="duffing",
    )
    return PlantSetup(
        plant,
        np.array([-1.5, -2.0]),
        np.array([1.5, 2.0]),
        0.01,
        "1 (dimensionless)",
        {"x1": 0.0, "x2": 0.0, "u": 0.0},
        values,
        "Holmes (1979), Phil. Trans. R. Soc. A 292; Guckenheimer & Holmes (1983), Sec. 2.2",
    )


#: Uppal, Ray & Poore (1974): Damkoehler number, activation energy, heat of reaction, cooling.
CSTR_PARAMETERS: dict[str, float] = {"Da": 0.072, "gamma": 20.0, "B": 8.0, "beta": 0.3}


def cstr(*, d: float = 0.03) -> PlantSetup:
    """Exothermic CSTR of Uppal, Ray & Poore (1974) at its unstable middle steady state.

    ``z1' = -z1 + Da (1 - z1) k(z2)``, ``z2' = -z2 + B Da (1 - z1) k(z2) + beta (u_c - z2)``
    with ``k(z2) = exp(z2 / (1 + z2 / gamma))``: Uppal, Ray & Poore, Chem. Eng. Sci. 29
    (1974) 967-985, with the parameter set ``Da = 0.072, gamma = 20, B = 8, beta = 0.3``
    common in the nonlinear-control literature. ``z1`` is the conversion, ``z2`` the
    temperature ``gamma (T - T_f) / T_f`` (one unit is ``T_f / gamma``, about 15 K for
    ``T_f = 300 K``), ``u_c`` the coolant temperature on the same scale. Time is in
    residence times ``V / q``. At ``u_c = 0`` there are three steady states, ``(0.144,
    0.886)``, ``(0.447, 2.752)`` and ``(0.765, 4.705)``, and the middle one is a saddle.

    The plant is shifted to the middle one: ``x = z - z_op``, ``u = u_c``,
    ``y = x2 + d u`` (temperature). ``k`` is written ``exp(gamma - gamma^2 / (gamma + z2))``,
    the same function with ``z2`` appearing once, so its interval bounds on the box are
    tight. The box ``|x1| <= 0.2`` (conversion 0.25-0.65), ``|x2| <= 1`` (about +-15 K) gives
    two scheduling parameters (4 vertices). ``d = 0.03`` keeps the zero dynamics Hurwitz on
    it: with ``d = 0.1`` they are not at a vertex.
    """
    from scipy.optimize import brentq  # imported on use: 0.3 s the other plants do not need

    p = CSTR_PARAMETERS
    Da, gamma, Bh, beta = p["Da"], p["gamma"], p["B"], p["beta"]

    def k(z2: Any) -> Any:
        return ca.exp(gamma - gamma**2 / (gamma + z2))

    def x1_of(z2: float) -> float:  # first steady-state equation solved for z1
        r = Da * float(k(z2))
        return r / (1.0 + r)

    z2_op = brentq(lambda z2: Bh * x1_of(z2) - (1 + beta) * z2, 1.5, 4.0, xtol=1e-15)
    z1_op = x1_of(z2_op)
    x = ca.SX.sym("x", 2)
    z1, z2 = z1_op + x[0], z2_op + x[1]
    rate = Da * (1 - z1) * k(z2)
    f = ca.vertcat(-z1 + rate, -z2 + Bh * rate - beta * z2)
    f = f - ca.Function("f0", [x], [f])(np.zeros(2))  # remove the ~1e-16 rounding residue
    plant = Plant(
        x,
        f,
        B=[[0.0], [beta]],
        C=[[0.0, 1.0]],
        D=[[_feedthrough(d)]],
        state_names=("conversion", "temperature"),
        input_names=("coolant_temperature",),
        output_names=("temperature",),
        name="cstr",
    )
    return PlantSetup(
        plant,
        np.array([-0.2, -1.0]),
        np.array([0.2, 1.0]),
        0.01,
        "residence time V/q (dimensionless)",
        {"conversion": z1_op, "temperature": z2_op, "coolant_temperature": 0.0},
        {**p, "d": float(d)},
        "Uppal, Ray & Poore (1974), Chem. Eng. Sci. 29, 967-985",
    )


#: Johansson (2000), Table I, and the minimum-phase operating point P- of Table II.
TANK_PARAMETERS: dict[str, float] = {
    "A1": 28.0,  # cm^2, tank cross-sections
    "A2": 32.0,
    "A3": 28.0,
    "A4": 32.0,
    "a1": 0.071,  # cm^2, outlet holes
    "a2": 0.057,
    "a3": 0.071,
    "a4": 0.057,
    "kc": 0.50,  # V/cm, level sensors
    "g": 981.0,  # cm/s^2
    "k1": 3.33,  # cm^3/(V s), pumps
    "k2": 3.35,
    "gamma1": 0.70,  # valve flow splits
    "gamma2": 0.60,
    "v1": 3.00,  # V, pump voltages at the operating point
    "v2": 3.00,
}


def quadruple_tank(*, d: float = 0.1) -> PlantSetup:
    """Quadruple-tank process of Johansson (2000), minimum-phase setting, levels in cm.

    ``h1' = (-a1 sqrt(2 g h1) + a3 sqrt(2 g h3) + gamma1 k1 v1) / A1``,
    ``h2' = (-a2 sqrt(2 g h2) + a4 sqrt(2 g h4) + gamma2 k2 v2) / A2``,
    ``h3' = (-a3 sqrt(2 g h3) + (1 - gamma2) k2 v2) / A3``,
    ``h4' = (-a4 sqrt(2 g h4) + (1 - gamma1) k1 v1) / A4``, ``y = kc (h1, h2)``:
    K. H. Johansson, "The quadruple-tank process", IEEE Trans. Control Syst. Technol. 8(3)
    (2000) 456-465, eqs. (1)-(2), with the parameters of his Table I (``A1 = A3 = 28 cm^2``,
    ``A2 = A4 = 32 cm^2``, ``a1 = a3 = 0.071 cm^2``, ``a2 = a4 = 0.057 cm^2``,
    ``kc = 0.50 V/cm``, ``g = 981 cm/s^2``) and the operating point P- of Table II
    (``k1, k2 = 3.33, 3.35 cm^3/(V s)``, ``gamma1, gamma2 = 0.70, 0.60``, ``v1 = v2 = 3 V``;
    minimum phase since ``1 < gamma1 + gamma2``). Time in seconds.

    The model's equilibrium at ``v = (3, 3) V`` is ``h0 = (12.26, 12.78, 1.63, 1.41) cm``
    (the table lists the measured 12.4, 12.7, 1.8, 1.4) with time constants
    ``T_i = A_i / a_i sqrt(2 h0_i / g) = 62, 91, 23, 30 s`` (table: 62, 90, 23, 30). The
    plant is shifted there: ``x = h - h0`` (cm), ``u = v - v0`` (V), ``y = kc (x1, x2) + d u``
    (V). The box ``x1, x2 in [-6, 6]``, ``x3, x4 in [-1, 2]`` keeps every level strictly
    positive (the upper tanks at 0.63 and 0.41 cm or more), so ``sqrt`` is smooth, and below
    the 20 cm tank height. It gives four scheduling parameters ``1 / sqrt(h_i)`` (16
    vertices).
    """
    p = TANK_PARAMETERS
    two_g = 2.0 * p["g"]
    v0 = np.array([p["v1"], p["v2"]])
    inflow = np.array(  # pump flows into tanks 1-4 at v0, cm^3/s
        [
            p["gamma1"] * p["k1"] * v0[0],
            p["gamma2"] * p["k2"] * v0[1],
            (1 - p["gamma2"]) * p["k2"] * v0[1],
            (1 - p["gamma1"]) * p["k1"] * v0[0],
        ]
    )
    a = np.array([p["a1"], p["a2"], p["a3"], p["a4"]])
    A = np.array([p["A1"], p["A2"], p["A3"], p["A4"]])
    # steady state: outflow of each upper tank = its inflow; lower tanks add the upper outflow
    out = inflow + np.array([inflow[2], inflow[3], 0.0, 0.0])
    h0 = (out / a) ** 2 / two_g
    x = ca.SX.sym("x", 4)
    q = [a[i] * ca.sqrt(two_g * (h0[i] + x[i])) for i in range(4)]  # outflows, cm^3/s
    f = ca.vertcat(
        (-q[0] + q[2] + inflow[0]) / A[0],
        (-q[1] + q[3] + inflow[1]) / A[1],
        (-q[2] + inflow[2]) / A[2],
        (-q[3] + inflow[3]) / A[3],
    )
    f = f - ca.Function("f0", [x], [f])(np.zeros(4))  # remove the ~1e-17 rounding residue
    B = np.array(
        [
            [p["gamma1"] * p["k1"] / A[0], 0.0],
            [0.0, p["gamma2"] * p["k2"] / A[1]],
            [0.0, (1 - p["gamma2"]) * p["k2"] / A[2]],
            [(1 - p["gamma1"]) * p["k1"] / A[3], 0.0],
        ]
    )
    kc = p["kc"]
    plant = Plant(
        x,
        f,
        B=B,
        C=[[kc, 0.0, 0.0, 0.0], [0.0, kc, 0.0, 0.0]],
        D=_feedthrough(d) * np.eye(2),
        state_names=("h1", "h2", "h3", "h4"),
        input_names=("v1", "v2"),
        output_names=("y1", "y2"),
        name="quadruple_tank",
    )
    op = {f"h{i + 1}": float(h0[i]) for i in range(4)} | {"v1": v0[0], "v2": v0[1]}
    return PlantSetup(
        plant,
        np.array([-6.0, -6.0, -1.0, -1.0]),
        np.array([6.0, 6.0, 2.0, 2.0]),
        0.01,
        "s",
        op,
        {**p, "d": float(d)},
        "Johansson (2000), IEEE Trans. Control Syst. Technol. 8(3), 456-465",
    )


#: Hauser, Sastry & Kokotovic (1992): B = M / (J_b / R^2 + M) for a solid ball, G in m/s^2.
BALL_AND_BEAM_PARAMETERS: dict[str, float] = {"B": 0.7143, "G": 9.81}


def ball_and_beam(*, d: float = 0.05) -> PlantSetup:
    """Ball and beam of Hauser, Sastry & Kokotovic (1992), with a small feedthrough.

    ``x = (r, r', theta, theta')``, ``x' = (x2, B (x1 x4^2 - G sin x3), x4, 0) + e4 u``,
    ``y = r + d u``: J. Hauser, S. Sastry, P. Kokotovic, "Nonlinear control via approximate
    input-output linearization: the ball and beam example", IEEE Trans. Autom. Control 37(3)
    (1992) 392-398, with ``B = M / (J_b / R^2 + M) = 0.7143`` (solid ball) and
    ``G = 9.81 m/s^2``. ``u`` is the beam's angular acceleration (rad/s^2) after their input
    transformation of the torque; ``r`` in m, ``theta`` in rad, time in s. Every state
    ``(r, 0, 0, 0)`` is an equilibrium; the linearisation at the origin is the chain
    ``y/u = -B G / s^4`` (all four eigenvalues at 0).

    This is the catalogue's negative example. With ``y = r + d u`` the zero dynamics at the
    origin satisfy ``s^4 = B G / d``, unstable for every ``d != 0``, so no K, L, G certifies
    detection on any box (``docs/certificates.md``, Sec. 5); the preflight says so. The box
    ``|r| <= 0.5 m``, ``|r'| <= 1 m/s``, ``|theta| <= pi/4``, ``|theta'| <= 1 rad/s`` gives
    three scheduling parameters, ``theta'^2``, ``r theta'`` and ``cos(theta)`` (8 vertices).
    """
    p = BALL_AND_BEAM_PARAMETERS
    x = ca.SX.sym("x", 4)
    f = ca.vertcat(x[1], p["B"] * (x[0] * x[3] ** 2 - p["G"] * ca.sin(x[2])), x[3], 0)
    plant = Plant(
        x,
        f,
        B=[[0.0], [0.0], [0.0], [1.0]],
        C=[[1.0, 0.0, 0.0, 0.0]],
        D=[[_feedthrough(d)]],
        state_names=("r", "dr", "theta", "dtheta"),
        input_names=("ddtheta",),
        output_names=("r",),
        name="ball_and_beam",
    )
    q = np.pi / 4
    return PlantSetup(
        plant,
        np.array([-0.5, -1.0, -q, -1.0]),
        np.array([0.5, 1.0, q, 1.0]),
        0.01,
        "s",
        {"r": 0.0, "dr": 0.0, "theta": 0.0, "dtheta": 0.0, "ddtheta": 0.0},
        {**p, "d": float(d)},
        "Hauser, Sastry & Kokotovic (1992), IEEE Trans. Autom. Control 37(3), 392-398",
    )


def catalogue() -> dict[str, PlantSetup]:
    """The five literature plants with their default parameters, keyed by name."""
    setups = (van_der_pol(), duffing(), cstr(), quadruple_tank(), ball_and_beam())
    return {s.name: s for s in setups}
