"""The paper's numerical example (Section VII), written once: plants, polytopes, noise, the
replay scenario and its detection windows, and gains from the paper or from a file.

The robot's Jacobian depends on ``sin x1`` only, so its polytope needs no state bounds (all
infinite). The scenario: replay from 70 s, detector window sigma = 2 s, uniform noise bounds
0.05 per component, horizon 100 s, threshold of Theorem 1 (:func:`detector_threshold`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import DESIGN_FORMAT, read_json
from ..design.result import DesignResult
from ..detection.residual_energy import ResidualEnergyDetector
from ..exceptions import CertificateError, DimensionError, FileFormatError, InvalidInputError
from ..gains import Gains
from ..model.plants import single_link_robot, three_state_example
from ..model.polytope import JacobianPolytope
from ..signals.attacks import ReplayAttack
from ..signals.chaotic import ChaoticWatermark
from ..signals.noise import UniformNoise
from ..signals.watermarks import BernoulliWatermark, GaussianWatermark, NoWatermark, Watermark
from ..simulation.scenario import Scenario
from .constants import PAPER_GAINS, paper_gains

if TYPE_CHECKING:
    from ..certify.thresholds import TheoreticalThreshold

__all__ = [
    "ATTACK_START",
    "NOISE_BOUND",
    "PLANTS",
    "T_FINAL",
    "WATERMARKS",
    "WINDOW",
    "analyze_gains",
    "example_polytope",
    "gains_for",
    "make_watermark",
    "replay_windows",
    "robot_polytope",
    "robot_scenario",
    "robot_threshold",
]

#: Section VII: replay start (s), detector window sigma (s), horizon (s), noise bound.
ATTACK_START, WINDOW, T_FINAL, NOISE_BOUND = 70.0, 2.0, 100.0, 0.05
#: Plants with a ready polytope, and the watermarks of the comparison runs.
PLANTS = ("robot", "three-state")
WATERMARKS = ("chaotic", "bernoulli", "gaussian", "none")


def robot_polytope() -> JacobianPolytope:
    """Jacobian polytope of the paper's single-link robot (no state bounds needed)."""
    plant = single_link_robot()
    inf = np.full(plant.n_states, np.inf)
    return JacobianPolytope.from_box(plant, -inf, inf)


def example_polytope(name: str) -> JacobianPolytope:
    """The polytope of a ready plant: ``robot`` or ``three-state`` (``|x1| <= 2``)."""
    if name == "robot":
        return robot_polytope()
    if name == "three-state":
        return JacobianPolytope.from_box(
            three_state_example(), [-2.0, -np.inf, -np.inf], [2.0, np.inf, np.inf]
        )
    raise InvalidInputError(f"unknown plant {name!r}; expected one of {PLANTS}")


def make_watermark(name: str) -> Watermark:
    """The Rossler watermark of the paper (``chaotic``) or a comparison signal."""
    if name == "chaotic":
        return ChaoticWatermark.rossler_prototype4()
    if name == "bernoulli":
        return BernoulliWatermark(period=0.1)
    if name == "gaussian":
        return GaussianWatermark()
    if name == "none":
        return NoWatermark()
    raise InvalidInputError(f"unknown watermark {name!r}; expected one of {WATERMARKS}")


def robot_threshold(
    gains: Gains, noise: UniformNoise, poly: JacobianPolytope | None = None
) -> TheoreticalThreshold:
    """Theorem 1 threshold of the robot for ``gains`` (the paper's continuous-time reading)."""
    # imported on use: a Monte-Carlo command with a given threshold needs no LMI (nor cvxpy)
    from ..certify.thresholds import theorem1_threshold

    return theorem1_threshold(robot_polytope() if poly is None else poly, gains, noise)


def robot_scenario(
    gains: Gains,
    *,
    watermark: str = "chaotic",
    threshold: float | None,
    noise: float = NOISE_BOUND,
    t_final: float = T_FINAL,
    dt: float = 0.01,
    attack_start: float = ATTACK_START,
    lag: float | None = None,
    attack_input: float = 0.0,
    window: float = WINDOW,
    rtol: float = 1e-6,
    atol: float = 1e-8,
) -> Scenario:
    """The replay scenario of Section VII for ``gains`` (defaults: the paper's settings)."""
    return replay_scenario(
        single_link_robot(),
        gains,
        watermark=watermark,
        threshold=threshold,
        noise=noise,
        t_final=t_final,
        dt=dt,
        attack_start=attack_start,
        lag=lag,
        attack_input=attack_input,
        window=window,
        rtol=rtol,
        atol=atol,
    )


def replay_scenario(
    plant: Any,
    gains: Gains,
    *,
    box: JacobianPolytope | None = None,
    watermark: str,
    threshold: float | None,
    noise: float,
    t_final: float,
    dt: float,
    attack_start: float,
    lag: float | None,
    attack_input: float,
    window: float,
    rtol: float,
    atol: float,
) -> Scenario:
    """The replay scenario of Section VII on ``plant`` (watermark by name, uniform noise
    bounds ``noise`` on every component, the residual-energy detector); ``box`` is checked."""
    return Scenario(
        plant,
        gains,
        t_final=t_final,
        dt=dt,
        watermark=make_watermark(watermark),
        attack=ReplayAttack(attack_start, lag=lag, input_offset=attack_input),
        detector=ResidualEnergyDetector(window=window, threshold=threshold),
        noise=UniformNoise(noise, noise),
        box=box,
        rtol=rtol,
        atol=atol,
    )


def replay_windows(attack_start: float, window: float) -> tuple[float, float]:
    """The window ``[b0, b1]`` before the attack in which the paper reads max g: ``[20, T - 1]``;
    an early attack starts it at sigma (and ends it at T if ``T - 1`` comes first)."""
    T = attack_start
    b0 = 20.0 if T - 1.0 > 20.0 else window
    return b0, (T - 1.0 if T - 1.0 > b0 else T)


def analyze_gains(poly: JacobianPolytope, gains: Gains, *, eps: float = 1e-3) -> dict[str, Any]:
    """Certify beta (Prop. 3), alpha under both output readings (Prop. 4) and eps1, eps2."""
    from ..certify.incremental import detection_gain, performance_gain  # imported on use (cvxpy)
    from ..certify.rates import contraction_rates

    return {
        "gains": gains.to_dict(),
        "beta": detection_gain(poly, gains.K, gains.L, gains.G),
        "alpha_paper": performance_gain(poly, gains.K, gains.G, eps=eps, output="paper"),
        "alpha_physical": performance_gain(poly, gains.K, gains.G, eps=eps, output="physical"),
        "rates": contraction_rates(poly, K=gains.K, L=gains.L),
    }


def gains_for(spec: str, poly: JacobianPolytope) -> Gains:
    """Gains named by ``spec``: ``paper-initial``, ``paper-opt`` or a file.

    A design file must match its checksum and pass :meth:`DesignResult.reverify` on
    ``poly`` (with the verifier's default margin, or else with the preflight's margin for
    the plant, ``docs/preflight.md`` Sec. 3, when that is smaller); a gains file must match
    its checksum if it has one.

    Raises
    ------
    FileFormatError
        The file is unreadable, damaged or edited (the message names it and "checksum"), or
        the design was made for another polytope.
    CertificateError
        The design file fails its re-verification on ``poly``.
    """
    if spec in PAPER_GAINS:
        return paper_gains(spec)
    doc = read_json(spec, "gains")
    if not (isinstance(doc, dict) and doc.get("format") == DESIGN_FORMAT):
        return _fitting(Gains.load(spec), spec, poly)
    design = DesignResult.load(spec)
    try:
        checks = design.reverify(poly)
        failed = [_failure(k, v) for k, v in checks.items() if not v.passed]
        small = _plant_margin(poly) if failed else None
        if small is not None:  # the margin rule of the preflight, from the plant, not the file
            checks = design.reverify(poly, margin=small)
    except (FileFormatError, CertificateError) as exc:
        raise type(exc)(f"{spec}: {exc}") from exc
    failed = [_failure(k, v) for k, v in checks.items() if not v.passed]
    if failed:
        raise CertificateError(
            f"{spec}: the design fails its re-verification on the {poly.plant.name} polytope "
            f"and is not used ({'; '.join(failed)})"
        )
    return design.gains


def _fitting(gains: Gains, spec: str, poly: JacobianPolytope) -> Gains:
    """``gains`` if their shapes fit the polytope's plant, else an error naming the file."""
    plant = poly.plant
    try:
        gains.check_plant(plant.n_states, plant.n_inputs, plant.n_outputs)
    except DimensionError as exc:
        raise DimensionError(
            f"{spec}: the gains do not fit the {plant.name} plant (n = {plant.n_states} "
            f"states, m = {plant.n_inputs} inputs, p = {plant.n_outputs} outputs): {exc}"
        ) from exc
    return gains


def _plant_margin(poly: JacobianPolytope) -> float | None:
    """The preflight's margin for this plant (``docs/preflight.md``, Sec. 3) if it is below
    the verifier's default: a design made in the plant's units (the practical method) is
    re-verified with the margin the plant's own numbers give, never one read from a file."""
    from ..certify.preflight import preflight
    from ..certify.verification import DEFAULT_MARGIN

    margin = preflight(poly).suggested.margin
    return margin if margin < DEFAULT_MARGIN else None


def _failure(name: str, check: Any) -> str:
    if check.vertex_min_eig.size == 0:  # a record of slacks (claims, gain bounds)
        bad = [k for k, v in check.constant_min_eig.items() if not v >= 0]
        return f"{name}: {', '.join(bad)}"
    return f"{name}: {check.describe()}"
