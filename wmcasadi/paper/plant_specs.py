"""Plants named on the command line: ``--plant NAME`` or ``--plant module.py:function``.

A name is the paper's ``robot``, the ``three-state`` example, or a catalogue plant
(:func:`wmcasadi.plants.catalogue`: ``van_der_pol``, ``duffing``, ``cstr``,
``quadruple_tank``, ``ball_and_beam``). ``path/to/module.py:function`` (or
``package.module:function``) calls ``function()``, which returns a
:class:`~wmcasadi.plants.PlantSetup`, a :class:`~wmcasadi.JacobianPolytope`, or a pair
``(plant, box)`` with ``box`` a pair of bound vectors ``(lower, upper)``. The result is a
:class:`PlantChoice`: the polytope, the plant's sample period and time unit (``"s"`` unless
the plant says otherwise), and the generic replay scenario of a plant.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import InvalidInputError
from ..gains import Gains
from ..model.plant import Plant
from ..model.plants import PlantSetup, catalogue
from ..model.polytope import JacobianPolytope
from ..signals.noise import UniformNoise
from ..simulation.scenario import Scenario
from .setups import example_polytope, make_watermark, replay_scenario

__all__ = [
    "PlantChoice",
    "certified_threshold",
    "plant_names",
    "plant_scenario",
    "plant_spec",
    "resolve_plant",
]

#: The paper's plants (no sample period of their own) and the catalogue's.
PAPER_PLANTS = ("robot", "three-state")


def plant_names() -> tuple[str, ...]:
    """Every name ``--plant`` accepts besides ``module:function``."""
    return (*PAPER_PLANTS, *catalogue())


@dataclass(frozen=True, eq=False)
class PlantChoice:
    """A plant resolved from ``--plant``.

    Attributes
    ----------
    spec : str
        What was given.
    polytope : JacobianPolytope
        The plant's Jacobian polytope on its box.
    dt : float or None
        The plant's suggested sample period (a PlantSetup's ``dt``), None if it gives none.
    time_unit : str
        Its time unit (a PlantSetup's ``time_unit``; ``"s"`` otherwise).
    """

    spec: str
    polytope: JacobianPolytope
    dt: float | None = None
    time_unit: str = "s"

    @property
    def plant(self) -> Plant:
        """The plant."""
        return self.polytope.plant

    @property
    def is_robot(self) -> bool:
        """True for the paper's robot (the paper's gain sets apply)."""
        return self.spec == "robot"


def plant_spec(text: str) -> str:
    """argparse type of ``--plant``: a known name or ``module:function`` (resolved later)."""
    if text in plant_names():
        return text
    module, sep, func = text.rpartition(":")
    if sep and module and func.isidentifier():
        return text
    raise argparse.ArgumentTypeError(
        f"expected one of {', '.join(plant_names())} or module.py:function; got {text!r}"
    )


def resolve_plant(spec: str) -> PlantChoice:
    """The plant named by ``spec`` (see the module docstring).

    Raises
    ------
    InvalidInputError
        If the module or function cannot be found or loaded, or the function returns
        something else than a PlantSetup, a JacobianPolytope or ``(plant, (lower, upper))``;
        the message names ``--plant``.
    """
    if spec in PAPER_PLANTS:
        return PlantChoice(spec, example_polytope(spec))
    setups = catalogue()
    if spec in setups:
        return _from_setup(spec, setups[spec])
    return _from_result(spec, _load_function(spec)())


def _from_setup(spec: str, setup: PlantSetup) -> PlantChoice:
    return PlantChoice(spec, setup.polytope(), setup.dt, setup.time_unit)


def _load_function(spec: str) -> Any:
    module, _, func = spec.rpartition(":")
    try:
        if module.endswith(".py"):
            path = Path(module)
            if not path.is_file():
                raise InvalidInputError(f"--plant {spec}: the file {path} does not exist")
            name = f"wmcasadi_user_plant_{path.stem}"
            loader = importlib.util.spec_from_file_location(name, path)
            if loader is None or loader.loader is None:
                raise InvalidInputError(f"--plant {spec}: cannot load {path} as a module")
            mod = importlib.util.module_from_spec(loader)
            sys.modules[name] = mod
            loader.loader.exec_module(mod)
        else:
            mod = importlib.import_module(module)
    except InvalidInputError:
        raise
    except Exception as exc:  # the user's module: any error is reported on one line
        raise InvalidInputError(
            f"--plant {spec}: importing {module} failed ({type(exc).__name__}: {exc})"
        ) from exc
    fn = getattr(mod, func, None)
    if not callable(fn):
        raise InvalidInputError(f"--plant {spec}: {module} has no function {func!r}")
    return fn


def _from_result(spec: str, obj: Any) -> PlantChoice:
    if isinstance(obj, PlantSetup):
        return _from_setup(spec, obj)
    if isinstance(obj, JacobianPolytope):
        return PlantChoice(spec, obj)
    if isinstance(obj, tuple | list) and len(obj) == 2 and isinstance(obj[0], Plant):
        plant, box = obj
        if isinstance(box, JacobianPolytope):
            return PlantChoice(spec, box)
        try:
            lower, upper = box
        except (TypeError, ValueError) as exc:
            raise InvalidInputError(
                f"--plant {spec}: the box must be a pair (lower, upper) of bound vectors"
            ) from exc
        return PlantChoice(spec, JacobianPolytope.from_box(plant, lower, upper))
    raise InvalidInputError(
        f"--plant {spec}: the function must return a wmcasadi.plants.PlantSetup, a "
        f"JacobianPolytope or (Plant, (lower, upper)); got {type(obj).__name__}"
    )


def plant_scenario(
    choice: PlantChoice,
    gains: Gains,
    *,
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
    """The replay scenario of Section VII for any plant: its box is checked (``left_box``)
    where it is finite, and noise bounds are per component in the plant's units."""
    box = None
    if np.all(np.isfinite(choice.polytope.lower)) and np.all(np.isfinite(choice.polytope.upper)):
        box = choice.polytope
    return replay_scenario(
        choice.plant,
        gains,
        box=box,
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


def certified_threshold(
    poly: JacobianPolytope, gains: Gains, noise: UniformNoise, dt: float, watermark: str
) -> float:
    """The certified threshold of the sampled loop (:func:`wmcasadi.detector_threshold` at
    ``dt`` with the watermark's bounds: the reachable-set certificate, docs/threshold.md)."""
    # imported on use: a Monte-Carlo command with a given threshold needs no LMI (nor cvxpy)
    from ..certify.thresholds import detector_threshold

    return float(
        detector_threshold(poly, gains, noise, dt=dt, watermark=make_watermark(watermark)).threshold
    )
