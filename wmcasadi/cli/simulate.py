"""``wmcasadi simulate``: the paper's robot replay scenario (Section VII) on CVODES.

Attack at 70 s, window sigma = 2 s, uniform noise bounds 0.05, horizon 100 s, threshold of
Theorem 1 from the Lemma 3 certificate of ``wmcasadi.rates.observer_certificate_for_bound``
(the verified R, eps1 with the tightest observer-error bound) on the robot's Jacobian
polytope (all state bounds infinite: A_x depends on sin x1 only); see ``paper/setups.py``.
With ``--plant`` the same scenario runs on any plant (``paper/plant_specs.py``), with gains
from a file, in the plant's time unit, and the states checked against its box.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from .._io import jsonable
from ..exceptions import InvalidInputError
from ..paper.constants import PAPER_GAINS
from ..paper.plant_specs import certified_threshold, plant_scenario, plant_spec, resolve_plant
from ..paper.setups import (
    ATTACK_START,
    NOISE_BOUND,
    T_FINAL,
    WATERMARKS,
    WINDOW,
    gains_for,
    replay_windows,
    robot_polytope,
    robot_scenario,
    robot_threshold,
)
from ..signals.noise import UniformNoise
from ..simulation.scenario import INTEGRATORS
from ..simulation.simulate import simulate
from ._common import count, finite, nonnegative, positive, writable_dir

__all__ = ["add_parser"]


def add_parser(sub: Any) -> None:
    """Register the ``simulate`` subcommand."""
    p = sub.add_parser(
        "simulate",
        help="closed-loop replay-attack run of the paper's robot (Figs. 4-7)",
        description="Simulate the robot with observer, watermark, replay attack and the "
        "residual-energy detector on CVODES; threshold from Theorem 1 unless given.",
    )
    p.add_argument(
        "--plant",
        type=plant_spec,
        default=None,
        help="robot (default), three-state, a catalogue plant or module.py:function (see "
        "wmcasadi design --help); other plants than the robot need --gains FILE, and their "
        "default threshold is the certified reachable-set one at --dt (the robot's stays "
        "Theorem 1's)",
    )
    p.add_argument("--watermark", choices=WATERMARKS, default="chaotic")
    p.add_argument(
        "--gains",
        default="paper-opt",
        help="paper-initial, paper-opt (default) or a JSON file (Gains.save or a design) "
        "with gains for the robot (this command simulates the robot only); a design file "
        "must match its checksum and pass its re-verification on the robot's polytope",
    )
    p.add_argument("--seed", type=count, default=0, help="noise/watermark seed (default 0)")
    p.add_argument("--out", type=Path, default=None, help="directory for figures and the result")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--t-final", type=positive, default=T_FINAL, help="horizon in s (default 100)")
    p.add_argument(
        "--attack-start", type=positive, default=ATTACK_START, help="replay start (default 70)"
    )
    p.add_argument(
        "--lag",
        type=positive,
        default=None,
        help="replay lag T, y^a(t) = y(t - T) (default: the attack start, recording from 0)",
    )
    p.add_argument("--attack-input", type=finite, default=0.0, help="offset added to u^a")
    p.add_argument(
        "--window", type=positive, default=WINDOW, help="detector window sigma (default 2)"
    )
    p.add_argument(
        "--noise", type=nonnegative, default=NOISE_BOUND, help="noise bound per component"
    )
    p.add_argument("--dt", type=positive, default=0.01, help="sample step (default 0.01)")
    p.add_argument("--threshold", type=positive, default=None, help="override the threshold")
    p.add_argument("--rtol", type=positive, default=1e-6)
    p.add_argument("--atol", type=positive, default=1e-8)
    p.add_argument(
        "--integrator",
        choices=INTEGRATORS,
        default="cvodes",
        help="cvodes (default) or rk4: the compiled fixed-step fast path (docs/simulation.md)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Execute ``wmcasadi simulate``."""
    if args.out is not None:
        writable_dir("--out", args.out)  # before the run, so that it is never lost
    choice = None if args.plant in (None, "robot") else resolve_plant(args.plant)
    poly = robot_polytope() if choice is None else choice.polytope
    if choice is not None and args.gains in PAPER_GAINS:
        raise InvalidInputError(
            f"--gains {args.gains}: the paper's gains are for the robot; give --gains FILE "
            f"(a design of {poly.plant.name}, e.g. from wmcasadi design --plant {args.plant})"
        )
    gains = gains_for(args.gains, poly)
    noise = UniformNoise(args.noise, args.noise)
    theory = robot_threshold(gains, noise, poly) if args.noise > 0 else None
    threshold, source = _threshold(args, choice, poly, gains, noise, theory)
    build = robot_scenario if choice is None else _plant_scenario(choice)
    scenario = build(
        gains,
        watermark=args.watermark,
        threshold=threshold,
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
    tic = time.perf_counter()
    res = simulate(scenario, seed=args.seed)
    wall = time.perf_counter() - tic
    T = args.attack_start
    b0, b1 = replay_windows(T, args.window)
    before, after = res.max_g(b0, b1), res.max_g(T, args.t_final)
    summary: dict[str, Any] = {
        "watermark": args.watermark,
        "gains": gains.name,
        "seed": args.seed,
        "first_alarm": res.first_alarm,
        "detection_delay": res.detection_delay,
        "false_alarm": res.false_alarm,
        "attack_start": res.attack_start,
        "threshold": threshold,
        "threshold_source": source,
        "xtilde_bar": None if theory is None else theory.xtilde_bar,
        "eps1": None if theory is None else theory.eps1,
        "max_g_before": before,
        "max_g_after": after,
        "D": after / before if before > 0 else None,  # NaN-free: None when undefined
        "left_box": res.left_box,
        "watermark_power": res.watermark_power,
        "wall_time_s": wall,
    }
    if args.out is not None:
        from ..plotting.simulation import save_simulation_figures  # matplotlib only if asked

        save_simulation_figures(res, args.out)
        res.save(args.out / "result.npz")
        summary["out"] = str(args.out)
    if choice is not None:
        summary["plant"], summary["time_unit"] = poly.plant.name, choice.time_unit
    if args.json:
        print(json.dumps(jsonable(summary), allow_nan=False))
    else:
        if choice is not None:
            print(f"plant {poly.plant.name}, times in {choice.time_unit}")
        print(res.summary())
        print(
            f"threshold {threshold}, max g on [{b0:g}, {T - 1:g}] = {before:.4g}, "
            f"on [{T:g}, {args.t_final:g}] = {after:.4g}, D = {summary['D']}; "
            f"wall time {wall:.2f} s"
        )
    return 0


def _threshold(
    args: argparse.Namespace, choice: Any, poly: Any, gains: Any, noise: Any, theory: Any
) -> tuple[float | None, str]:
    """The threshold and its source: the argument; for another plant than the robot the
    certified reachable-set one at --dt; else Theorem 1's (the paper's robot runs)."""
    if args.threshold is not None:
        return args.threshold, "argument"
    if choice is not None and args.noise > 0:
        return certified_threshold(poly, gains, noise, args.dt, args.watermark), "certified"
    return (None if theory is None else theory.threshold), "theorem1"


def _plant_scenario(choice: Any) -> Any:
    """:func:`robot_scenario`'s signature for another plant."""

    def build(gains: Any, **kw: Any) -> Any:
        return plant_scenario(choice, gains, **kw)

    return build
