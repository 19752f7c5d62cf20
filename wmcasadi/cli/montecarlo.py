"""``wmcasadi montecarlo``: many seeded replay runs of the paper's robot (Section VII).

The scenario is ``wmcasadi simulate``'s (``paper/setups.py``); ``--runs`` runs are
simulated in chunks over a process pool (or in-process, or on Dask), stored as they finish
when ``--store`` is given (the same command resumes an interrupted batch), and summarised
at a threshold of the kind ``--threshold`` names (docs/montecarlo.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .._io import jsonable
from ..exceptions import InvalidInputError
from ..experiments.montecarlo import monte_carlo
from ..experiments.result import MonteCarloResult
from ..experiments.thresholds import THRESHOLD_KINDS, Threshold, threshold_for
from ..model.polytope import JacobianPolytope
from ..paper.constants import PAPER_GAINS, paper_gains
from ..paper.plant_specs import plant_scenario, plant_spec, resolve_plant
from ..paper.setups import (
    ATTACK_START,
    NOISE_BOUND,
    T_FINAL,
    WATERMARKS,
    WINDOW,
    gains_for,
    robot_polytope,
    robot_scenario,
)
from ..simulation.scenario import INTEGRATORS, Scenario
from ._common import (
    add_executor_options,
    at_least,
    count,
    finite,
    nonnegative,
    positive,
    writable_dir,
)

__all__ = ["add_parser"]


def _threshold_arg(text: str) -> str | float:
    if text in THRESHOLD_KINDS:
        return text
    try:
        return positive(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(
            f"expected one of {', '.join(THRESHOLD_KINDS)} or a number > 0; got {text!r}"
        ) from exc


def _probability(text: str) -> float:
    v = positive(text)
    if v >= 1:
        raise argparse.ArgumentTypeError(f"expected a probability in (0, 1); got {text!r}")
    return v


def add_parser(sub: Any) -> None:
    """Register the ``montecarlo`` subcommand."""
    p = sub.add_parser(
        "montecarlo",
        help="Monte-Carlo statistics of the robot's replay detection (Tables I-II)",
        description="Simulate --runs seeded replay runs of the robot and report the detection "
        "rate (Clopper-Pearson interval), delays, false alarms and D at a threshold of the "
        "kind --threshold names; --store keeps every finished chunk and resumes.",
    )
    p.add_argument(
        "--plant",
        type=plant_spec,
        default=None,
        help="robot (default), three-state, a catalogue plant or module.py:function (see "
        "wmcasadi design --help); other plants than the robot need --gains FILE",
    )
    p.add_argument("--watermark", choices=WATERMARKS, default="chaotic")
    p.add_argument(
        "--gains",
        default="paper-opt",
        help="paper-initial, paper-opt (default) or a JSON file (Gains.save or a design) "
        "with gains for the robot; a design file must pass its re-verification",
    )
    p.add_argument("--seed", type=count, default=0, help="master seed (default 0)")
    p.add_argument("--runs", type=at_least(1), default=100, help="number of runs (default 100)")
    p.add_argument(
        "--threshold",
        type=_threshold_arg,
        default="theory",
        help="theory (Theorem 1, default), certified (with the hold-error term), empirical "
        "(calibrated on attack-free runs, --false-alarm) or a number",
    )
    p.add_argument(
        "--false-alarm",
        type=_probability,
        default=0.01,
        help="target false-alarm probability of --threshold empirical (default 0.01)",
    )
    p.add_argument(
        "--calibration-runs",
        type=at_least(1),
        default=None,
        help="attack-free runs of --threshold empirical (default: the fewest the "
        "guarantee needs, ceil(1/p - 1))",
    )
    p.add_argument(
        "--store",
        type=Path,
        default=None,
        help="SQLite file of the runs: finished chunks are kept, the same command "
        "resumes (calibration runs go to STORE.calibration)",
    )
    add_executor_options(p)
    p.add_argument(
        "--chunk-size",
        type=at_least(1),
        default=None,
        help="runs stacked per batch (default 16, or the store's)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory for montecarlo.json (with the records) and figures",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument(
        "--integrator",
        choices=INTEGRATORS,
        default="cvodes",
        help="cvodes (default) or rk4: the compiled fixed-step fast path (docs/simulation.md)",
    )
    _scenario_options(p)
    p.set_defaults(func=run)


def _scenario_options(p: Any) -> None:
    """The scenario options of ``wmcasadi simulate`` (same names and defaults)."""
    p.add_argument("--t-final", type=positive, default=T_FINAL, help="horizon in s (default 100)")
    p.add_argument(
        "--attack-start", type=positive, default=ATTACK_START, help="replay start (default 70)"
    )
    p.add_argument(
        "--lag",
        type=positive,
        default=None,
        help="replay lag T, y^a(t) = y(t - T) (default: the attack start)",
    )
    p.add_argument("--attack-input", type=finite, default=0.0, help="offset added to u^a")
    p.add_argument(
        "--window", type=positive, default=WINDOW, help="detector window sigma (default 2)"
    )
    p.add_argument(
        "--noise", type=nonnegative, default=NOISE_BOUND, help="noise bound per component"
    )
    p.add_argument("--dt", type=positive, default=0.01, help="sample step (default 0.01)")
    p.add_argument("--rtol", type=positive, default=1e-6)
    p.add_argument("--atol", type=positive, default=1e-8)


def _resolve_threshold(
    args: argparse.Namespace, scenario: Scenario, polytope: Callable[[], JacobianPolytope]
) -> Threshold:
    if not isinstance(args.threshold, str):
        return Threshold("custom", float(args.threshold), {"source": "--threshold"})
    store = None
    if args.store is not None:
        store = args.store.with_name(args.store.name + ".calibration")
    th = threshold_for(
        args.threshold,
        scenario,
        poly=None if args.threshold == "empirical" else polytope(),
        runs=args.calibration_runs,
        false_alarm=args.false_alarm,
        seed=args.seed,
        executor=args.executor,
        store=store,
        workers=args.workers,
        progress=not args.no_progress,
    )
    if not th.value > 0:
        raise InvalidInputError(
            f"the {args.threshold} threshold is {th.value:g} (noise bound {args.noise:g}): "
            "every positive g would alarm; give --threshold VALUE or a noise bound > 0"
        )
    return th


def run(args: argparse.Namespace) -> int:
    """Execute ``wmcasadi montecarlo``."""
    if args.out is not None:
        writable_dir("--out", args.out)  # before the work, so that it is never lost
    choice = None if args.plant in (None, "robot") else resolve_plant(args.plant)
    paper = args.gains in PAPER_GAINS
    if choice is not None and paper:
        raise InvalidInputError(
            f"--gains {args.gains}: the paper's gains are for the robot; give --gains FILE"
        )

    @functools.cache  # built once, for the gains file and the threshold alike
    def polytope() -> JacobianPolytope:
        # the robot's only when needed: the paper's gains at a given threshold need none (0.7 s)
        return robot_polytope() if choice is None else choice.polytope

    gains = paper_gains(args.gains) if paper else gains_for(args.gains, polytope())
    build: Any = robot_scenario
    if choice is not None:

        def build(g: Any, **kw: Any) -> Any:
            return plant_scenario(choice, g, **kw)

    scenario = build(
        gains,
        watermark=args.watermark,
        threshold=None,
        noise=args.noise,
        t_final=args.t_final,
        dt=args.dt,
        attack_start=args.attack_start,
        lag=args.lag,
        attack_input=args.attack_input,
        window=args.window,
        rtol=args.rtol,
        atol=args.atol,
    )
    scenario = dataclasses.replace(scenario, integrator=args.integrator)
    th = _resolve_threshold(args, scenario, polytope)
    res = monte_carlo(
        scenario,
        args.runs,
        seed=args.seed,
        executor=args.executor,
        store=args.store,
        workers=args.workers,
        chunk_size=args.chunk_size,
        threshold=th,
        progress=not args.no_progress,
    )
    if args.out is not None:
        _write(res, args.out)
    if args.json:
        row = res.table_row() | {
            "seed": args.seed,
            "store": None if args.store is None else str(args.store),
            "false_alarms_per_hour": res.statistics.false_alarms_per_hour,
            "detection_rate_any": res.statistics.detection_any.rate,
            "threshold_details": th.details,
        }
        print(json.dumps(jsonable(row), allow_nan=False))
    else:
        print(res.summary())
    return 0


def _write(res: MonteCarloResult, out: Path) -> None:
    from ..plotting.experiments import save_experiment_figures  # matplotlib only if asked

    (out / "montecarlo.json").write_text(json.dumps(res.to_dict(), allow_nan=False))
    save_experiment_figures(res, out)
