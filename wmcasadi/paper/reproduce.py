"""``wmcasadi reproduce``: the paper's numerical section (Section VII), then more.

:func:`reproduce` designs the initial and co-designed gains at alpha = 4 and 1 (Algorithm 2,
cached), computes the three thresholds of every table row once (theory, certified, empirical),
simulates every row once with :func:`~wmcasadi.monte_carlo` into stores in the output
directory (resumable) and applies every threshold to the same run records, then writes
``summary.json``, ``tables.md``, CSV files, the figures and a ``README.md``
(docs/reproduce.md).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from .._io import jsonable
from .._validation import check_int, check_seed
from ..exceptions import InvalidInputError
from ..experiments.executors import resolve_executor, shutdown_pool
from ._repro_cache import ThresholdCache
from ._repro_designs import Designs, DesignSettings, make_designs
from ._repro_noise import d_vs_noise
from ._repro_runs import (
    Case,
    CaseResult,
    compute_thresholds,
    run_case,
)
from ._repro_scenarios import no_watermark_runs, paper_scenario, power_matched_watermark
from ._repro_summary import build_summary, write_outputs
from .constants import DEFAULT_RUNS, FAST_RUNS, PAPER_OPT_GAINS
from .setups import ATTACK_START, NOISE_BOUND, T_FINAL, robot_polytope, robot_scenario

__all__ = ["DEFAULT_RUNS", "FAST_RUNS", "ReproduceConfig", "reproduce"]

_ROWS = {
    "alpha=4": ("initial", "optimized", "paper_initial", "paper"),
    "alpha=1": ("initial", "optimized"),
}


@dataclass(frozen=True)
class ReproduceConfig:
    """What :func:`reproduce` computes (the presets: :meth:`preset`).

    Attributes
    ----------
    runs : int
        Monte-Carlo runs per table row (the paper: 1000).
    seed : int
        Master seed of every batch (run i: ``run_seed(seed, i)``; calibration runs on the
        disjoint stream 1).
    t_final, attack_start, noise, dt : float
        The Section VII scenario: 100 s, replay from 70 s, noise bounds 0.05, dt 0.01 s.
    certified_method : {"peak", "best", "ellipsoid"}
        Method of the certified threshold (:func:`~wmcasadi.detector_threshold`). Default
        ``"peak"``: on every row of the tables ``"best"`` (the smaller of the ellipsoid and
        the peak bound) returned the peak bound, and the ellipsoid LMIs took 12-62 s per
        gain set against 1-3 s (docs/reproduce.md).
    false_alarm : float
        Target false-alarm probability of the empirical threshold.
    calibration_runs : int, optional
        Attack-free runs of the empirical threshold (None: the fewest the guarantee needs,
        ``ceil(1/false_alarm - 1)``). The default 31 runs as four chunks of 8 (monte_carlo's
        default chunks) on two workers; the guarantee is then ``P(false alarm) <= 1/32``.
    chunk_size : int, optional
        Runs stacked per batch in the table rows' stores (default monte_carlo's
        ``default_chunk_size``: 16 for 64 runs, so that both workers of a 2-core machine
        stay busy to the end).
    noise_levels, noise_runs, noise_rows
        Noise bounds, runs per point and alpha = 4 gain sets of the D-against-noise figure
        (Fig. 8).
    power_matched_rows : tuple of str
        Alpha = 4 rows also simulated with the chaotic watermark scaled to the Bernoulli
        watermark's average power.
    designs : DesignSettings
        Algorithm 2's settings and the trade-off's alphas.
    fast : bool
        Whether this is the fast preset (recorded in the outputs).
    """

    runs: int = DEFAULT_RUNS
    seed: int = 0
    t_final: float = T_FINAL
    attack_start: float = ATTACK_START
    noise: float = NOISE_BOUND
    dt: float = 0.01
    certified_method: str = "peak"
    false_alarm: float = 0.05
    calibration_runs: int | None = 31
    chunk_size: int | None = None
    noise_levels: tuple[float, ...] = (0.01, 0.02, 0.05, 0.1)
    noise_runs: int = 6
    power_matched_rows: tuple[str, ...] = ("optimized", "paper")
    noise_rows: tuple[str, ...] = ("initial", "optimized", "paper_initial", "paper")
    designs: DesignSettings = field(default_factory=DesignSettings)
    fast: bool = False

    def __post_init__(self) -> None:
        check_int("runs", self.runs)
        check_seed(self.seed)
        if self.certified_method not in ("best", "ellipsoid", "peak"):
            raise InvalidInputError(
                f"certified_method must be 'best', 'ellipsoid' or 'peak'; got "
                f"{self.certified_method!r}"
            )
        if not 0.0 < self.false_alarm < 1.0:
            raise InvalidInputError(f"false_alarm must be in (0, 1); got {self.false_alarm!r}")
        if self.calibration_runs is not None and self.calibration_runs < max(
            2, math.ceil(1.0 / self.false_alarm - 1.0 - 1e-12)
        ):
            raise InvalidInputError(
                f"calibration_runs = {self.calibration_runs} is too few for false_alarm = "
                f"{self.false_alarm:g}: the guarantee needs ceil(1/p - 1) runs (and at least 2)"
            )
        if self.noise_runs < 1 or not self.noise_levels:
            raise InvalidInputError("noise_levels must be non-empty and noise_runs >= 1")
        if not 0.0 < self.attack_start < self.t_final:
            raise InvalidInputError(
                f"attack_start must lie in (0, t_final = {self.t_final:g}); got "
                f"{self.attack_start!r}"
            )
        # the scenario checks the rest (horizon a multiple of dt, window, ...) before any work
        robot_scenario(
            PAPER_OPT_GAINS,
            threshold=None,
            noise=self.noise,
            t_final=self.t_final,
            dt=self.dt,
            attack_start=self.attack_start,
        )

    @classmethod
    def preset(cls, *, fast: bool = False, runs: int | None = None, **changes: Any) -> Any:
        """The default (``fast=False``) or the fast configuration, with ``runs`` and any
        field changed."""
        base = cls()
        if fast:
            base = replace(
                base,
                runs=FAST_RUNS,
                chunk_size=8,  # 16 runs as two chunks: both workers of a 2-core machine
                false_alarm=0.1,
                calibration_runs=9,
                noise_levels=(0.02, 0.05, 0.1),
                noise_runs=3,
                noise_rows=("initial", "optimized"),
                power_matched_rows=("paper",),
                fast=True,
                designs=replace(base.designs, tradeoff_alphas=(1.0, 2.0, 4.0, 8.0)),
            )
        if runs is not None:
            base = replace(base, runs=runs)
        return replace(base, **changes)

    @property
    def n_calibration(self) -> int:
        """Attack-free runs of the empirical threshold."""
        if self.calibration_runs is not None:
            return self.calibration_runs
        return max(2, math.ceil(1.0 / self.false_alarm - 1.0 - 1e-12))


class _Clock:
    """Elapsed time per phase, and the log lines of the progress output."""

    def __init__(self, progress: bool) -> None:
        self.t0 = self.t = time.perf_counter()
        self.progress = progress
        self.phases: dict[str, float] = {}

    def log(self, msg: str) -> None:
        if self.progress:
            tqdm.write(f"[{time.perf_counter() - self.t0:6.0f} s] {msg}")

    def phase(self, name: str) -> None:
        now = time.perf_counter()
        self.phases[name] = now - self.t
        self.t = now


def _cases(cfg: ReproduceConfig, designs: Designs) -> tuple[list[Case], dict[str, Any]]:
    cases = [
        Case(wm, a, row, paper_scenario(cfg, designs.gains(a, row), wm))
        for wm in ("chaotic", "bernoulli")
        for a, rows in _ROWS.items()
        for row in rows
    ]
    scaled, info = power_matched_watermark(cfg.dt)
    for row in cfg.power_matched_rows:
        sc = paper_scenario(cfg, designs.gains("alpha=4", row), scaled)
        cases.append(Case("chaotic_power_matched", "alpha=4", row, sc))
    return cases, info


def reproduce(
    out: str | Path,
    config: ReproduceConfig | None = None,
    *,
    executor: Any = None,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Reproduce Section VII into the directory ``out`` and return ``summary.json``'s content.

    Parameters
    ----------
    out : str or Path
        Output directory (created); its ``stores/`` and ``cache/`` make a second call
        resume: finished runs, designs and thresholds are not computed again.
    config : ReproduceConfig, optional
        Default :meth:`ReproduceConfig.preset` (``runs = DEFAULT_RUNS``).
    executor : None, "process", "serial", "dask" or concurrent.futures.Executor
        Where the runs and the thresholds are computed (as in :func:`~wmcasadi.monte_carlo`);
        one pool serves the whole call.
    workers : int, optional
        Processes of the default pool or of "dask" (default: all cores).
    progress : bool
        Progress bars and one log line per step (stderr).

    Returns
    -------
    dict
        The summary (docs/reproduce.md gives the schema).
    """
    cfg = config or ReproduceConfig.preset()
    root = Path(out)
    for d in ("cache", "stores", "figures"):
        (root / d).mkdir(parents=True, exist_ok=True)
    clock = _Clock(progress)
    poly = robot_polytope()
    designs = make_designs(
        poly,
        root / "cache",
        cfg.designs,
        t_final=cfg.t_final,
        attack_start=cfg.attack_start,
        step=clock.log,
    )
    clock.phase("designs")
    cases, power = _cases(cfg, designs)
    pool, close = resolve_executor(executor, workers)
    try:
        results = _simulate(cfg, cases, root, pool if pool is not None else "serial", clock)
        noise = d_vs_noise(cfg, designs, results, root / "stores", pool or "serial", clock.log)
        clock.phase("D against noise")
    except BaseException:
        if close is not None and pool is not None:
            shutdown_pool(pool, cancel=True)
            close = None
        raise
    finally:
        if close is not None:
            close()
    none_run, none_info = no_watermark_runs(cfg, designs.gains("alpha=4", "optimized"))
    summary = build_summary(cfg, designs, results, power, noise)
    summary["no_watermark"] = jsonable(none_info)
    clock.log("figures")
    from ._repro_figures import write_figures  # matplotlib only when drawing

    summary["figures"] = write_figures(root, none_run, summary, designs, results, cfg)
    clock.phase("figures")
    summary["timing"] = {"phases": clock.phases, "seconds": time.perf_counter() - clock.t0}
    write_outputs(root, summary)
    clock.log(f"done: {root}")
    return summary


def _simulate(
    cfg: ReproduceConfig, cases: list[Case], root: Path, pool: Any, clock: _Clock
) -> dict[str, CaseResult]:
    clock.log(
        f"thresholds of {len(cases)} gain/watermark pairs (theory, certified: "
        f"{cfg.certified_method})"
    )
    th = compute_thresholds(
        cases,
        ThresholdCache(root / "cache" / "thresholds.json"),
        method=cfg.certified_method,
        pool=None if pool == "serial" else pool,
        progress=clock.progress,
    )
    clock.phase("thresholds")
    results = {}
    for k, case in enumerate(cases, 1):
        mine = {kind: th[(case.stem, kind)] for kind in ("theory", "certified")}
        results[case.stem] = run_case(
            case,
            mine,
            root / "stores",
            runs=cfg.runs,
            seed=cfg.seed,
            calibration=(cfg.n_calibration, cfg.false_alarm),
            pool=pool,
            progress=clock.progress,
            chunk_size=cfg.chunk_size,
            log=partial(_prefixed, clock, f"[{k}/{len(cases)}]"),
        )
    clock.phase("Monte Carlo")
    return results


def _prefixed(clock: _Clock, prefix: str, msg: str) -> None:
    clock.log(f"{prefix} {msg}")
