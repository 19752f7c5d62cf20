"""Detector thresholds of three kinds, named in every table (docs/montecarlo.md).

- ``theory``: Theorem 1 (eq. dete_no_attack_pro), as the paper computes it: the
  continuous-time reading, without the sample-and-hold term (:func:`theorem1_threshold`);
- ``certified``: the tightest threshold the toolkit can prove for the sampled loop:
  :func:`~wmcasadi.detector_threshold` at the scenario's ``dt`` and watermark, the
  reachable-set certificate with the hold error bounded from the plant over the box
  (docs/threshold.md, R1-R9);
- ``empirical``: :func:`calibrate_threshold`, an order statistic of the healthy maxima of g
  over attack-free runs whose seeds are disjoint from the evaluation runs.

:func:`threshold_for` resolves a kind by name.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from .._validation import check_seed, check_type
from ..exceptions import InvalidInputError
from ..model.polytope import JacobianPolytope
from ..signals.attacks import NoAttack
from ..simulation.scenario import Scenario
from .calibration import empirical_threshold
from .montecarlo import monte_carlo
from .seeds import CALIBRATION

__all__ = [
    "THRESHOLD_KINDS",
    "Threshold",
    "threshold_for",
    "calibrate_threshold",
]

#: The threshold kinds, in the order of the tables.
THRESHOLD_KINDS = ("theory", "certified", "empirical")


@dataclass(frozen=True)
class Threshold:
    """A detector threshold with its kind and how it was obtained.

    Attributes
    ----------
    kind : str
        One of :data:`THRESHOLD_KINDS`.
    value : float
        The threshold vartheta.
    details : dict
        JSON-ready provenance (certificate values, hold error, calibration rank, ...).
    """

    kind: str
    value: float
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {"kind": self.kind, "value": self.value, "details": self.details}


def _healthy_scenario(scenario: Scenario) -> tuple[Scenario, float]:
    """The attack-free scenario over the healthy part ``[0, T]`` and ``T``."""
    T = scenario.attack.start
    if T is None:
        return scenario, scenario.t_final
    horizon = max(float(T), scenario.detector.window)
    return replace(scenario, attack=NoAttack(), t_final=horizon), float(T)


def _polytope(scenario: Scenario, poly: Any) -> Any:
    if poly is not None:
        return poly
    n = scenario.plant.n_states
    lo, up = scenario.box if scenario.box is not None else (np.full(n, -np.inf), np.full(n, np.inf))
    return JacobianPolytope.from_box(scenario.plant, lo, up)


def calibrate_threshold(
    scenario: Scenario,
    runs: int,
    *,
    false_alarm: float = 0.01,
    seed: int,
    executor: Any = None,
    store: Any = None,
    workers: int | None = None,
    progress: bool = False,
) -> Threshold:
    """Empirical threshold with false-alarm probability at most ``false_alarm`` per run.

    Simulates ``runs`` attack-free runs over the healthy part ``[0, T)`` of the scenario,
    with seeds from the calibration stream (``SeedSequence(seed, spawn_key=(1, i))``,
    disjoint from the evaluation stream 0 of :func:`~wmcasadi.monte_carlo`), and returns the
    order statistic of rank ``k = ceil((runs + 1)(1 - false_alarm))`` of their maxima of g
    (:func:`~wmcasadi.empirical_threshold`).

    Guarantee: for a run exchangeable with the calibration runs (same scenario, fresh seed),
    ``P(max of g on [0, T) > threshold) <= 1 - k / (runs + 1) <= false_alarm``, marginally
    over the calibration sample; so the expected false-alarm rate of evaluation runs is at
    most ``false_alarm``.  It needs ``runs >= 1/false_alarm - 1`` (99 for 1%).

    ``executor``, ``store``, ``workers`` and ``progress`` are as in ``monte_carlo`` (the
    store then holds the calibration runs and must not be the evaluation store).
    """
    check_type(
        "scenario", scenario, Scenario, "a wmcasadi.Scenario (e.g. wm.Scenario(plant, gains, ...))"
    )
    healthy, T = _healthy_scenario(scenario)
    mc = monte_carlo(healthy, runs, seed=seed, seed_stream=CALIBRATION, executor=executor,
                     store=store, workers=workers, progress=progress)  # fmt: skip
    if scenario.attack.start is None:  # healthy everywhere: alarms count on [0, t_final]
        peaks = np.array([[r.max_healthy] for r in mc.records])
    else:  # an attack at T: the healthy samples are t < T
        peaks = np.array([[r.max_healthy_before(T)] for r in mc.records])
    value = empirical_threshold(peaks, false_alarm)
    n = len(peaks)
    k = int(np.ceil((n + 1) * (1.0 - false_alarm) - 1e-12))
    return Threshold(
        "empirical",
        value,
        {
            "false_alarm": false_alarm,
            "runs": n,
            "rank": k,
            "seed": seed,
            "seed_stream": CALIBRATION,
            "healthy_window": [0.0, T],
            "guarantee": f"P(false alarm in a new run) <= 1 - {k}/{n + 1} = "
            f"{1 - k / (n + 1):.4g} <= {false_alarm}",
        },
    )


def threshold_for(
    kind: str,
    scenario: Scenario,
    *,
    poly: Any = None,
    hold_error: float | None = None,
    runs: int | None = None,
    false_alarm: float = 0.01,
    seed: int = 0,
    executor: Any = None,
    store: Any = None,
    workers: int | None = None,
    progress: bool = False,
    certificate_options: dict[str, Any] | None = None,
) -> Threshold:
    """The threshold of ``kind`` for ``scenario`` (see the module docstring).

    Parameters
    ----------
    kind : {"theory", "certified", "empirical"}
    scenario : Scenario
        Plant, gains, noise (bounds), box and horizon.
    poly : JacobianPolytope, optional
        For ``theory`` and ``certified``; default from the scenario's box (all of R^n
        without one).
    hold_error : float, optional
        For ``theory``: a bound on ``||h||`` added to Theorem 1 (default 0, the paper's).
    runs, false_alarm, seed, executor, store, workers, progress
        For ``empirical`` (:func:`calibrate_threshold`; ``runs`` defaults to the smallest
        count the guarantee needs, ``ceil(1/false_alarm - 1)``).
    certificate_options : dict, optional
        Passed to the certificate (``margin``, ``n_samples``, ``seed``, ``solver``, ...).
    """
    if kind not in THRESHOLD_KINDS:
        raise InvalidInputError(f"threshold kind must be one of {THRESHOLD_KINDS}; got {kind!r}")
    seed = check_seed(seed)
    if kind == "empirical":
        n = runs if runs is not None else int(np.ceil(1.0 / false_alarm - 1.0 - 1e-12))
        return calibrate_threshold(scenario, n, false_alarm=false_alarm, seed=seed,
                                   executor=executor, store=store, workers=workers,
                                   progress=progress)  # fmt: skip
    # imported on use: a Monte-Carlo command with a given threshold needs no LMI (nor cvxpy)
    from ..certify.thresholds import detector_threshold, theorem1_threshold

    opts = dict(certificate_options or {})
    poly_ = _polytope(scenario, poly)
    if kind == "theory":
        th: Any = theorem1_threshold(poly_, scenario.gains, scenario.noise,
                                     hold_error=float(hold_error or 0.0), **opts)  # fmt: skip
        details = {"method": "theorem1", **th.to_dict()}
    else:
        th = detector_threshold(poly_, scenario.gains, scenario.noise, dt=scenario.dt,
                                watermark=scenario.watermark, x0=scenario.x0,
                                xhat0=scenario.xhat0, **opts)  # fmt: skip
        details = th.to_dict()
    details.pop("threshold", None)
    return Threshold(kind, float(th.threshold), details)
