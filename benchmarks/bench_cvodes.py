"""The CVODES path's settings, measured (issue 11, item 2), and the 8 x 1000-run protocol.

Robot, paper-opt, Section VII protocol (``--quick``: 20 s with the replay from 14 s).  Every
table is measured in this run; ratios matter (the machine is shared):

1. Method and tolerances: CVODES steps and right-hand-side evaluations per 0.01 s sample
   step (benchmarks/_cvodes_steps.py, one run), max |g - g_ref| / max g_ref against the
   library at rtol 1e-11, and ms/run of the library (batches of 16).
2. Restart strategy: the library's restart at every sample step against one CVODES call over
   a multi-point grid with the inputs as piecewise-constant controls (no restart at the
   jumps, casadi issue 3189): g error and ms/run.
3. Grouping and cores: ms/run of stacked batches of B runs on CasADi's VM and with the
   right-hand side compiled to C (compiled once, then found in the disk cache), and of B
   single-run integrators in one compiled map (``Function.map(B, "serial")`` and
   ``map(B, "thread", 2)``), which gives every run its own error control.
4. ``max_num_steps``: the largest number of CVODES steps any sample step took over 16 runs,
   and the time to report the finite-time blow-up of x' = x^2 with 10000 and 500.
5. Peak memory (VmHWM of a fresh process) of ``monte_carlo`` with 100 and 1000 runs.
6. ``--protocol``: 8 configurations x ``--runs`` runs (default 1000) of 100 s with the
   default pool, against numpy RK4 measured in the same run (``x numpy``).  The 8
   configurations: gains paper-initial / paper-opt x chaotic / Bernoulli watermark x noise
   bound 0.05 / 0.1 (the paper's alpha = 1 designs are not printed; the cost of a run does
   not depend on which gains it uses).

Run: ``python benchmarks/bench_cvodes.py [--quick] [--protocol [--runs 1000]]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np
from _common import load_line, machine_header, sci, table
from _cvodes_steps import count_steps
from _reference import Protocol, draw_inputs, numpy_rk4

import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.paper.setups import robot_scenario
from wmcasadi.simulation import _cache
from wmcasadi.simulation._loop import Layout, _single_run_functions, solver_settings

HERE = Path(__file__).resolve().parent


def timed(fun: Callable[[], object]) -> float:
    tic = time.perf_counter()
    fun()
    return time.perf_counter() - tic


def ms_per_run(sc: wm.Scenario, runs: int, batch: int) -> float:
    wm.simulate_batch(sc, list(range(batch)), batch_size=batch)  # build (and maybe JIT)
    return 1e3 * timed(lambda: wm.simulate_batch(sc, list(range(runs)), batch_size=batch)) / runs


def tolerances(protocol: Protocol) -> list[list[str]]:
    sc = protocol.scenario()
    ref = wm.simulate(dataclasses.replace(sc, rtol=1e-11, atol=1e-13), seed=0).g
    inp = draw_inputs(protocol, [0])
    rows = []
    for method, rtol, atol in (("adams", 1e-6, 1e-8), ("bdf", 1e-6, 1e-8), ("adams", 1e-5, 1e-7),
                               ("adams", 1e-6, 1e-7), ("adams", 1e-7, 1e-9)):  # fmt: skip
        extra = None if method == "adams" else {
            "linear_multistep_method": "bdf", "nonlinear_solver_iteration": "newton"}  # fmt: skip
        c = count_steps(protocol, [0], rtol=rtol, atol=atol, inputs=inp, options=extra)
        s = dataclasses.replace(sc, method=method, rtol=rtol, atol=atol)
        g = wm.simulate(s, seed=0).g
        rows.append([f"{method} rtol {rtol:g} atol {atol:g}", f"{c.nsteps.mean():.2f}",
                     f"{c.nfevals.mean():.2f}", sci(np.abs(g - ref).max() / ref.max()),
                     f"{ms_per_run(s, 32, 16):.1f}"])  # fmt: skip
    return rows


def restart(protocol: Protocol) -> list[list[str]]:
    """The library (restart per step) against a multi-point grid without restarts."""
    sc = protocol.scenario()
    ref = wm.simulate(dataclasses.replace(sc, rtol=1e-11, atol=1e-13), seed=0)
    lib = wm.simulate(sc, seed=0)
    t_lib = timed(lambda: wm.simulate(sc, seed=0))
    # the same loop before the attack, with the sample-and-hold inputs as CVODES controls:
    # omega, nu, xi held per step; y_rec = y_k needs the state at t_k, which a grid without
    # restarts gives at the grid points
    N = protocol.start_step
    lay = Layout(4, 1, 1, 0)
    out1, ode1 = _single_run_functions(sc.plant, sc.gains, sc.watermark, lay, sc.dt)
    x, u = ca.SX.sym("x", lay.n_int), ca.SX.sym("u", 8)
    dae = {"x": x, "u": u, "ode": ode1(x, u)}
    opts = solver_settings(1e-6, 1e-8, "adams", None).cvodes_options()
    grid = list(np.arange(1, N + 1) * sc.dt)
    integ = ca.integrator("grid", "cvodes", dae, 0.0, grid, opts)
    inp = draw_inputs(protocol, [0])
    # y_rec needs the state at t_k: use the library's own samples for it (a best case)
    y_rec = lib.y_received[0, :N]
    U = np.vstack([inp.omega[:, :N, 0], y_rec, inp.xi[:N, 0], np.zeros((2, N))])
    z0 = np.zeros(lay.n_int)
    tic = time.perf_counter()
    Z = np.asarray(integ(x0=z0, u=U)["xf"])
    t_grid = (time.perf_counter() - tic) * protocol.n_steps / N
    E = np.concatenate([[0.0], Z[-1]]) * sc.dt  # e is not reset: cumulative mean energy
    w = protocol.window_steps
    g_grid = (E[w:] - E[:-w]) / protocol.window
    g_ref = ref.g[w : N + 1]
    return [
        ["restart at every sample step (library)", sci(np.abs(lib.g - ref.g).max() / ref.g.max()),
         f"{1e3 * t_lib:.0f}"],
        ["one multi-point grid, no restart (before the attack)",
         sci(np.abs(g_grid - g_ref).max() / g_ref.max()), f"{1e3 * t_grid:.0f} (scaled)"],
    ]  # fmt: skip


def grouping(protocol: Protocol, quick: bool) -> list[list[str]]:
    sc = protocol.scenario()
    rows = []
    for B in (1, 4, 16, 32, 64):
        vm = ms_per_run(sc, max(B, 16 if quick else 32), B)
        loop = sc.compiled(B)
        tic = time.perf_counter()
        loop._compile()  # noqa: SLF001 - the switch to C the library makes after 1e5 run-steps
        t_jit = time.perf_counter() - tic
        c = ms_per_run(sc, max(B, 16 if quick else 32), B)
        rows.append([f"stacked B = {B}", f"{vm:.1f}", f"{c:.1f} ({loop.backend}, {t_jit:.1f} s)"])
        _cache._loops.clear()  # noqa: SLF001 - back to the VM for the next size
    rows += mapped(protocol, sc)
    return rows


def mapped(protocol: Protocol, sc: wm.Scenario) -> list[list[str]]:
    """B single-run CVODES integrators in one compiled map (own error control per run)."""
    lay = Layout(4, 1, 1, 0)
    out1, ode1 = _single_run_functions(sc.plant, sc.gains, sc.watermark, lay, sc.dt)
    X, P = ca.SX.sym("X", lay.n_int), ca.SX.sym("P", 8)
    opts = solver_settings(1e-6, 1e-8, "adams", None).cvodes_options()
    one = ca.integrator("one", "cvodes", {"x": X, "p": P, "ode": ode1(X, P)}, 0.0, sc.dt, opts)
    rows = []
    L, rng = 500, np.random.default_rng(0)
    for mode in ("serial", "thread"):
        for B in (16, 64):
            m = one.map(B, mode, 2) if mode == "thread" else one.map(B)
            Xm, Pm = ca.MX.sym("X", lay.n_int, B), ca.MX.sym("P", 8, B)
            step = ca.Function("s", [Xm, Pm], [m(x0=Xm, p=Pm)["xf"]])
            acc = step.mapaccum("acc", L)
            Pv = rng.uniform(-0.05, 0.05, (8, B * L))
            Pv[7] = 0.0
            x0 = np.zeros((lay.n_int, B))
            acc(x0, Pv)
            wall = timed(lambda acc=acc, x0=x0, Pv=Pv: acc(x0, Pv))
            ms = 1e3 * wall / B * protocol.n_steps / L
            rows.append([f"map({B}, {mode!r}) of one-run integrators", f"{ms:.1f}", "-"])
    return rows


def max_steps(protocol: Protocol) -> list[str]:
    c = count_steps(protocol, list(range(16)))
    per_run = [count_steps(protocol, [s]).nsteps for s in range(4)]
    x = ca.SX.sym("x", 1)
    plant = wm.Plant(x, x**2, [[1.0]], [[1.0]], [[0.0]])
    gains = wm.Gains(K=[[0.0]], L=[[0.0]], G=[[0.0]])
    out = [
        f"CVODES steps per sample step, 16 runs stacked: mean {c.nsteps.mean():.2f}, max "
        f"{c.nsteps.max()}; single runs: max {max(int(n.max()) for n in per_run)}",
    ]
    for mns in (10000, 500):
        sc = wm.Scenario(plant, gains, t_final=3.0, x0=[1.0], noise=wm.NoNoise(),
                         solver_options={"max_num_steps": mns})  # fmt: skip
        tic = time.perf_counter()
        try:
            wm.simulate(sc)
        except wm.SimulationError as exc:
            msg = str(exc).split(";")[0][:70]
        out.append(f"x' = x^2 with max_num_steps {mns}: {time.perf_counter() - tic:.2f} s to "
                   f"'{msg}...'")  # fmt: skip
    return out


MEMORY_CODE = """
import json, sys
sys.path.insert(0, {here!r})
from _reference import Protocol
import wmcasadi as wm
sc = Protocol(watermark="chaotic", t_final={t_final}, attack_start={start}).scenario(threshold=1.0)
res = wm.monte_carlo(sc, {runs}, seed=0, progress=False, executor="serial")
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM")][0].split()[1]
print(json.dumps({{"peak_kb": int(hwm), "runs": len(res.records)}}))
"""


def memory(protocol: Protocol) -> list[str]:
    out = []
    for runs in (100, 1000):
        code = MEMORY_CODE.format(here=str(HERE), t_final=protocol.t_final,
                                  start=protocol.attack_start, runs=runs)  # fmt: skip
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True)  # fmt: skip
        peak = json.loads(res.stdout.strip().splitlines()[-1])["peak_kb"] / 1024
        out.append(f"monte_carlo of {runs} runs (serial, CVODES, chaotic): peak {peak:.0f} MB")
    return out


def _cpu() -> float:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def protocol_rows(runs: int) -> list[list[str]]:
    """Wall and CPU time (this process and the pool's finished workers) per configuration."""
    rows, total, total_cpu = [], 0.0, 0.0
    ref = {}
    for wmk in ("chaotic", "bernoulli"):
        p = Protocol(watermark=wmk)
        inp = draw_inputs(p, list(range(1000)))
        c0, t0 = _cpu(), time.perf_counter()
        numpy_rk4(list(range(1000)), p, inputs=inp, keep_states=False)
        ref[wmk] = (1e3 * (time.perf_counter() - t0) / 1000, 1e3 * (_cpu() - c0) / 1000)
    for gains in ("paper-initial", "paper-opt"):
        for wmk in ("chaotic", "bernoulli"):
            for noise in (0.05, 0.1):
                sc = robot_scenario(paper_gains(gains), watermark=wmk, threshold=1.0, noise=noise)
                c0, t0 = _cpu(), time.perf_counter()
                wm.monte_carlo(sc, runs, seed=0, progress=False)
                wall, cpu = time.perf_counter() - t0, _cpu() - c0
                total, total_cpu = total + wall, total_cpu + cpu
                ms, mc = 1e3 * wall / runs, 1e3 * cpu / runs
                name = f"{gains}, {wmk}, noise {noise:g}"
                rows.append([name, f"{wall:.1f}", f"{ms:.1f}", f"{ms / ref[wmk][0]:.1f}",
                             f"{mc:.1f}", f"{mc / ref[wmk][1]:.1f}"])  # fmt: skip
    per = 1e3 / (8 * runs)
    rows.append(["all 8 configurations", f"{total:.1f}", f"{per * total:.1f}", "-",
                 f"{per * total_cpu:.1f}", "-"])  # fmt: skip
    print("  numpy RK4 reference (wall / CPU ms/run): " + ", ".join(
        f"{k} {v[0]:.2f} / {v[1]:.2f}" for k, v in ref.items()))  # fmt: skip
    # on a shared machine the wall stretches with the other jobs, the CPU time much less
    print(f"  all runs: {total:.0f} s wall, {total_cpu:.0f} s CPU; on 2 idle cores about "
          f"{total_cpu / 2:.0f} s (CPU / 2), {total_cpu / 2 / 60:.1f} min")  # fmt: skip
    return rows


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="20 s horizon")
    ap.add_argument("--protocol", action="store_true", help="the 8 x --runs protocol only")
    ap.add_argument("--runs", type=int, default=1000, help="runs per configuration")
    return ap.parse_args()


def main() -> None:
    args = parse()
    quick = dict(t_final=20.0, attack_start=14.0) if args.quick else {}
    p = Protocol(watermark="bernoulli", **quick)  # type: ignore[arg-type]
    print(machine_header("CVODES path settings, robot protocol",
                         "each table's first row; the library at rtol 1e-11 for g"))  # fmt: skip
    if args.protocol:
        print(f"8 configurations x {args.runs} runs, 100 s, monte_carlo default pool:")
        print(table(["configuration", "wall s", "ms/run", "x numpy", "CPU ms/run",
                     "CPU x numpy"], protocol_rows(args.runs)))  # fmt: skip
        print(load_line())
        return
    print("1. method and tolerances (Bernoulli, seed 0):")
    print(table(["CVODES", "steps/sample", "RHS evals/sample", "g err/max g", "ms/run B=16"],
                tolerances(p)))  # fmt: skip
    print("2. restart strategy:")
    print(table(["strategy", "g err/max g", "ms/run"], restart(p)))
    print("3. grouping and cores (ms/run, one process):")
    print(table(["layout", "VM", "C rhs (backend, compile s)"], grouping(p, args.quick)))
    print("4. max_num_steps:")
    for line in max_steps(p):
        print("  " + line)
    print("5. memory:")
    for line in memory(p):
        print("  " + line)
    print(load_line())
    _cache._loops = OrderedDict()  # noqa: SLF001


if __name__ == "__main__":
    main()
