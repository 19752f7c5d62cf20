"""The RK4 fast path (``Scenario(integrator="rk4")``) against the numpy RK4 reference (issue 11).

Protocol of Section VII (robot, paper-opt, uniform noise 0.05, dt = 0.01, 100 s, replay from
70 s, window 2 s; ``--quick``: 20 s, replay from 14 s).

Baseline: benchmarks/_reference.py ``numpy_rk4`` (RK4 at h = dt vectorised over 1000 runs,
inputs drawn beforehand and not timed), timed at the start and at the end of this script;
the mean is the baseline.  Rows (ms/run, and the ratio to the baseline):

- ``wmcasadi montecarlo --integrator rk4 --runs R`` as one command in a fresh process,
  start-up included (interpreter, imports, scenario, worker pool, compilation or the disk
  cache, every run, the result): once with an empty compile cache, once warm;
- ``wm.monte_carlo`` of the fast path in this process (process pool, 2 workers);
- ``summarise_batch`` (one core, no traces) and ``simulate_batch`` (one core, all traces);
- CVODES ``wm.monte_carlo`` on fewer runs, for comparison.

Accuracy (Bernoulli, seed 0): max |g - g_ref| / max g_ref of both integrators against
CVODES at rtol 1e-11.  Statistics: the same seeds through both integrators' ``monte_carlo``;
for 25 thresholds spread over the runs' g levels, the number of (run, threshold) pairs
whose alarm outcome differs, and the detection and false-alarm rates at the theory
threshold.  Scaling: ms/run of both paths against the number of runs, the horizon and the
state dimension (a chain of n linear stages).

Run: ``python benchmarks/bench_fastpath.py [--quick] [--watermark chaotic] [--runs 8000]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np
from _common import load_line, machine_header, sci, table
from _reference import Inputs, Protocol, draw_inputs, numpy_rk4

import wmcasadi as wm
from wmcasadi.simulation.simulate import summarise_batch


def timed(fun: Callable[[], object]) -> float:
    tic = time.perf_counter()
    fun()
    return time.perf_counter() - tic


def _cpu() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def measured(fun: Callable[[], object]) -> tuple[float, float]:
    """Wall seconds and CPU seconds (this process and its finished children)."""
    c0, t0 = _cpu(), time.perf_counter()
    fun()
    return time.perf_counter() - t0, _cpu() - c0


def baseline(protocol: Protocol, inputs: Inputs) -> tuple[float, float]:
    """Wall and CPU ms per run of numpy RK4 over the 1000 runs of ``inputs``."""
    seeds = list(inputs.seeds)
    wall, cpu = measured(lambda: numpy_rk4(seeds, protocol, inputs=inputs, keep_states=False))
    return 1e3 * wall / len(seeds), 1e3 * cpu / len(seeds)


def cli_row(protocol: Protocol, runs: int, cache: str) -> tuple[float, float, dict]:
    """Wall seconds of one ``wmcasadi montecarlo --integrator rk4`` command."""
    cmd = [
        sys.executable, "-c", "import sys; from wmcasadi.cli.main import main; sys.exit(main())",
        "montecarlo", "--integrator", "rk4", "--runs", str(runs), "--threshold", "0.05",
        "--watermark", protocol.watermark, "--t-final", f"{protocol.t_final:g}",
        "--attack-start", f"{protocol.attack_start:g}", "--no-progress", "--json",
    ]  # fmt: skip
    env = dict(os.environ, WMCASADI_CACHE_DIR=cache)
    found: list[str] = []

    def run() -> None:
        found.append(
            subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stdout
        )

    wall, cpu = measured(run)
    return wall, cpu, json.loads(found[0].strip().splitlines()[-1])


def accuracy(protocol: Protocol) -> list[list[str]]:
    sc = protocol.scenario()
    ref = wm.simulate(dataclasses.replace(sc, rtol=1e-11, atol=1e-13), seed=0).g
    rows = []
    for name, s in (
        ("CVODES defaults (rtol 1e-6, atol 1e-8)", sc),
        ("RK4 fast path, h = dt", dataclasses.replace(sc, integrator="rk4")),
        ("RK4 fast path, h = dt/2", dataclasses.replace(sc, integrator="rk4", rk4_substeps=2)),
    ):
        g = wm.simulate(s, seed=0).g
        rows.append([name, sci(np.abs(g - ref).max() / ref.max())])
    return rows


def statistics(protocol: Protocol, runs: int) -> list[str]:
    """Alarm outcomes of the same seeds through both integrators."""
    sc = protocol.scenario(threshold=0.05)
    mc = {
        name: wm.monte_carlo(s, runs, seed=11, progress=False)
        for name, s in (("cvodes", sc), ("rk4", dataclasses.replace(sc, integrator="rk4")))
    }
    a, b = mc["cvodes"], mc["rk4"]
    levels = np.concatenate([[r.max_healthy, r.max_attack] for r in a.records])
    grid = np.quantile(levels, np.linspace(0.02, 0.98, 25))
    differ = sum(
        ra.alarms_at(c) != rb.alarms_at(c)
        for ra, rb in zip(a.records, b.records, strict=True)
        for c in grid
    )
    max_rel = max(
        abs(rb.max_attack - ra.max_attack) / ra.max_attack
        for ra, rb in zip(a.records, b.records, strict=True)
    )
    return [
        f"{runs} seeds x {grid.size} thresholds: {differ} alarm outcomes differ",
        f"largest relative difference of max g after the attack: {max_rel:.1e}",
        f"at threshold 0.05: detection {a.detection_rate:.4f} (CVODES) / {b.detection_rate:.4f} "
        f"(RK4), false alarms {a.false_alarm_rate:.4f} / {b.false_alarm_rate:.4f}",
    ]


def chain(n: int, integrator: str, t_final: float) -> wm.Scenario:
    """n linear stages x_i' = -x_i + x_{i-1}, input into stage 0, output the last one."""
    A = -np.eye(n) + np.diag(np.ones(n - 1), -1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, n))
    C[0, -1] = 1.0
    plant = wm.plants.linear_plant(A, B, C, [[0.1]], name=f"chain{n}")
    gains = wm.Gains(K=np.full((1, n), 0.1), L=np.full((n, 1), 0.2), G=[[1.0]])
    return wm.Scenario(plant, gains, t_final=t_final, attack=wm.ReplayAttack(0.7 * t_final),
                       watermark=wm.BernoulliWatermark(0.1), integrator=integrator)  # fmt: skip


def per_run(sc: wm.Scenario, runs: int, batch: int, repeats: int = 3) -> float:
    """ms per run, the least of ``repeats`` timings (one timing let a shared core's noise
    put n = 16 below n = 8)."""
    summarise_batch(sc, list(range(batch)), batch_size=batch)  # build, compile
    call = lambda: summarise_batch(sc, list(range(runs)), batch_size=batch)  # noqa: E731
    return 1e3 * min(timed(call) for _ in range(repeats)) / runs


def scaling(protocol: Protocol, quick: bool) -> list[list[str]]:
    sc = protocol.scenario()
    fast = dataclasses.replace(sc, integrator="rk4")
    rows = []
    for runs in (64, 256) if quick else (64, 256, 1024):
        rows.append([f"runs = {runs}, {protocol.t_final:g} s", f"{per_run(fast, runs, 64):.2f}",
                     f"{per_run(sc, min(runs, 64), 16):.1f}"])  # fmt: skip
    for tf in (10.0, 20.0, 40.0):
        f = dataclasses.replace(fast, t_final=tf, attack=wm.ReplayAttack(0.7 * tf))
        c = dataclasses.replace(f, integrator="cvodes")
        rows.append([f"horizon {tf:g} s, 64 runs", f"{per_run(f, 64, 64):.2f}",
                     f"{per_run(c, 32, 16):.1f}"])  # fmt: skip
    for n in (2, 4, 8, 16):
        rows.append([f"chain of n = {n} states, 20 s, 64 runs",
                     f"{per_run(chain(n, 'rk4', 20.0), 64, 64):.2f}",
                     f"{per_run(chain(n, 'cvodes', 20.0), 32, 16):.1f}"])  # fmt: skip
    return rows


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 s horizon, 1000 runs")
    ap.add_argument("--watermark", default="bernoulli", choices=("bernoulli", "chaotic"))
    ap.add_argument("--runs", type=int, default=None, help="runs of the command (8000; 1000)")
    ap.add_argument("--stat-runs", type=int, default=None, help="seeds compared (256; 64)")
    ap.add_argument("--no-scaling", action="store_true")
    return ap.parse_args()


def main() -> None:
    args = parse()
    quick = dict(t_final=20.0, attack_start=14.0) if args.quick else {}
    protocol = Protocol(watermark=args.watermark, **quick)  # type: ignore[arg-type]
    runs = args.runs or (1000 if args.quick else 8000)
    what = f"{protocol.watermark}, {protocol.t_final:g} s, replay from {protocol.attack_start:g} s"
    print(machine_header(f"RK4 fast path, robot protocol ({what})",
                         "numpy RK4 at h = dt over 1000 runs, timed at start and end"))  # fmt: skip
    inputs = draw_inputs(protocol, list(range(1000)))
    base0 = baseline(protocol, inputs)
    print(f"  numpy RK4: {base0[0]:.2f} ms/run wall, {base0[1]:.2f} CPU", flush=True)
    rows: list[tuple[str, int, float, float]] = []
    with tempfile.TemporaryDirectory() as cold:
        wall, cpu, out = cli_row(protocol, runs, cold)
        rows.append((f"command, {runs} runs, start-up incl., empty compile cache", runs, wall, cpu))
        wall, cpu, out = cli_row(protocol, runs, cold)
        rows.append((f"command, {runs} runs, start-up incl., warm cache", runs, wall, cpu))
    print(f"  command: detection {out['detection_rate']:.4f}", flush=True)
    sc = protocol.scenario(threshold=0.05)
    fast = dataclasses.replace(sc, integrator="rk4")
    n_mc, n_cv = min(runs, 2000), 64 if args.quick else 256
    cases: list[tuple[str, int, Callable[[], object]]] = [
        (f"wm.monte_carlo rk4, {n_mc} runs (pool)", n_mc,
         lambda: wm.monte_carlo(fast, n_mc, seed=1, progress=False)),
        ("summarise_batch rk4, 1 core, 512 runs", 512,
         lambda: summarise_batch(fast, list(range(512)), batch_size=64)),
        ("simulate_batch rk4 (all traces), 1 core, 256 runs", 256,
         lambda: wm.simulate_batch(fast, list(range(256)), batch_size=64)),
        (f"wm.monte_carlo CVODES, {n_cv} runs (pool)", n_cv,
         lambda: wm.monte_carlo(sc, n_cv, seed=1, progress=False)),
    ]  # fmt: skip
    for name, n, fun in cases:
        rows.append((name, n, *measured(fun)))
    base1 = baseline(protocol, inputs)
    base = 0.5 * (base0[0] + base1[0])
    base_cpu = 0.5 * (base0[1] + base1[1])
    start_end = f"{base0[0]:.2f} / {base1[0]:.2f}"
    out_rows = [["numpy RK4, 1000 runs (start / end)", "1000", "-", start_end, "1.00",
                 f"{base_cpu:.2f}", "1.00"]]  # fmt: skip
    for name, n, wall, cpu in rows:
        ms, mc = 1e3 * wall / n, 1e3 * cpu / n
        out_rows.append([name, str(n), f"{wall:.1f}", f"{ms:.3f}", f"{ms / base:.3f}",
                         f"{mc:.3f}", f"{mc / base_cpu:.3f}"])  # fmt: skip
    print(table(["path", "runs", "wall s", "ms/run", "x numpy", "CPU ms/run", "CPU x numpy"],
                out_rows))  # fmt: skip
    print(
        f"baseline numpy RK4 = {base:.2f} ms/run wall, {base_cpu:.2f} ms/run CPU (mean of "
        "start and end); CPU counts this process and its finished children (the pool)"
    )
    print("accuracy on the Bernoulli run (seed 0) against CVODES at rtol 1e-11:")
    print(table(["path", "max|g - g_ref| / max g_ref"], accuracy(Protocol(**quick))))  # type: ignore[arg-type]
    print("statistics, the same seeds through both integrators' monte_carlo:")
    for line in statistics(protocol, args.stat_runs or (64 if args.quick else 256)):
        print("  " + line)
    if not args.no_scaling:
        print("scaling (ms/run, least of 3, one core; RK4 in batches of 64, CVODES of 16):")
        print(table(["case", "RK4 ms/run", "CVODES ms/run"], scaling(protocol, args.quick)))
    print(load_line())


if __name__ == "__main__":
    main()
