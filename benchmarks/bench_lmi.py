"""Co-design and thresholds against the vertex count 2 ... 256 (issue 11, LMI scale).

Plant: a chain of k tanks, each with one tanh in its drain, so the Jacobian polytope has
2^k vertices (k = 1..8):

    x_1' = -1.5 x_1 + 0.5 tanh(x_1) + u,  x_i' = -1.5 x_i + 0.5 tanh(x_i) + x_{i-1},
    y = 0.5 x_k + u.

Each diagonal Jacobian entry lies in [-1.5, -1]; with D = 1 and C = 0.5 e_k the zero
dynamics A - B C are Hurwitz at every vertex (ring of k lags with loop gain 0.5), which the
detection certificate needs.

Timed: ``wm.codesign`` (alpha = 4, ``--iterations`` iterations of Algorithm 2 after its
initial design) and ``wm.detector_threshold`` (Theorem 1: bisection on the Lemma 3 rate and
the rate grid of the tightest bound). Every LMI solve goes through
``wmcasadi.certify.lmi.solve``; a wrapper times each call and records its SolveInfo, so each
row splits into compile (wall inside the solve call minus Clarabel's time), solve
(Clarabel's time), verify (the independent numpy eigenvalue checks, ``verify``, and the
working sets' checks at all vertices) and the rest
(building the cvxpy expressions, sampling, Jacobians). ``cpu s`` is the process CPU time of
the row: the machine is shared, and under load the wall times stretch while the CPU time
does not. Modes:

* ``reuse``: the library as it is (DPP Parameters: a problem is compiled once and re-solved
  with new parameter values; each vertex condition one batched PSD constraint where that
  pays, ``wmcasadi.certify._vertex_lmi``; from 32 vertices on, solved by constraint
  generation over the vertices, ``wmcasadi.certify._working_set``, docs/lmi_scale.md);
* ``allvert``: as reuse, with every vertex condition solved on all vertices at once (the
  library before the constraint generation), up to ``--allvert-max-vertices``;
* ``pervertex``: as reuse, with every vertex condition built one vertex at a time (the
  formulation before the batching), up to ``--pervertex-max-vertices``;
* ``fresh``: every solve on a new ``cp.Problem`` of the same objective and constraints
  (compiled again, through the same DPP path: no reuse; the baseline of
  bench_codesign.py), up to ``--fresh-max-vertices``;
* ``const``: as fresh, compiled with ``ignore_dpp=True`` (parameters as constants, what
  code written without Parameters would compile), up to ``--const-max-vertices``. Results
  agree to the solver's accuracy.

Run: ``python benchmarks/bench_lmi.py [--quick]`` (``--quick``: up to 32 vertices).
``--only codesign|threshold`` times one task (threshold then uses the gains of one codesign
run, not timed, for every mode).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import cvxpy as cp
import numpy as np
from _common import load_line, machine_header, table

import wmcasadi as wm
import wmcasadi.certify._working_set as working_set
import wmcasadi.certify.lmi as lmi
import wmcasadi.certify.verification as verification
from wmcasadi.certify._vertex_lmi import VertexBasis
from wmcasadi.certify._working_set import VertexCondition


def _patch(real: Any, name: str, new: Any) -> list[Any]:
    mods = [
        mod
        for key, mod in list(sys.modules.items())
        if key.startswith("wmcasadi") and getattr(mod, name, None) is real
    ]
    for mod in mods:
        setattr(mod, name, new)
    return mods


@contextmanager
def timing_verify() -> Iterator[list[float]]:
    """Time every independent check (``verification.verify``) of wmcasadi, and the working
    sets' checks (inside a solve) apart."""
    real, spent = verification.verify, [0.0, 0.0]

    def timed(*a: Any, **kw: Any) -> Any:
        tic = time.perf_counter()
        try:
            return real(*a, **kw)
        finally:
            spent[0] += time.perf_counter() - tic

    mods = _patch(real, "verify", timed)
    violated = VertexCondition.violated

    def timed_violated(self: VertexCondition) -> list[int]:
        tic = time.perf_counter()
        try:
            return violated(self)
        finally:
            spent[1] += time.perf_counter() - tic

    VertexCondition.violated = timed_violated  # type: ignore[method-assign]
    try:
        yield spent
    finally:
        VertexCondition.violated = violated  # type: ignore[method-assign]
        for mod in mods:
            mod.verify = real  # type: ignore[attr-defined]


@contextmanager
def all_vertices(on: bool) -> Iterator[None]:
    """Solve every vertex condition on all vertices at once (no constraint generation)."""
    real = working_set.MIN_VERTICES
    if on:
        working_set.MIN_VERTICES = 10**9
    try:
        yield
    finally:
        working_set.MIN_VERTICES = real


@contextmanager
def counting_rounds() -> Iterator[list[int]]:
    """Count the problems handed to the solver (a constraint-generation solve: one per
    round)."""
    real, count = lmi._solve_retrying, [0]

    def counted(*a: Any, **kw: Any) -> Any:
        count[0] += 1
        return real(*a, **kw)

    lmi._solve_retrying = counted
    try:
        yield count
    finally:
        lmi._solve_retrying = real


@contextmanager
def per_vertex(on: bool) -> Iterator[None]:
    """Build every vertex condition one vertex at a time (the unbatched formulation)."""
    real = VertexBasis.pays
    if on:
        VertexBasis.pays = property(lambda self: False)  # type: ignore[method-assign,assignment]
    try:
        yield
    finally:
        VertexBasis.pays = real  # type: ignore[method-assign]


@contextmanager
def recording(mode: str) -> Iterator[list[Any]]:
    """Route every LMI solve of wmcasadi through a recorder; ``fresh`` solves a new Problem
    each time, ``const`` also compiles it with ``ignore_dpp=True``."""
    real = lmi.solve
    infos: list[Any] = []

    def recorded(problem: cp.Problem, **kw: Any) -> Any:
        key = id(problem)
        if mode in ("fresh", "const"):
            problem = cp.Problem(problem.objective, problem.constraints)
        if mode == "const":
            plain = problem.solve
            problem.solve = lambda *a, **o: plain(*a, ignore_dpp=True, **o)  # type: ignore[method-assign]
        tic = time.perf_counter()
        info = real(problem, **kw)
        infos.append((info, time.perf_counter() - tic, key))
        return info

    patched = _patch(real, "solve", recorded)
    try:
        yield infos
    finally:
        for mod in patched:
            mod.solve = real  # type: ignore[attr-defined]


def measure(fun: Callable[[], Any], mode: str) -> tuple[dict[str, float], Any]:
    with (
        recording(mode) as infos,
        timing_verify() as checks,
        per_vertex(mode == "pervertex"),
        all_vertices(mode == "allvert"),
        counting_rounds() as rounds,
    ):
        tic, cpu = time.perf_counter(), time.process_time()
        out = fun()
        wall, cpu = time.perf_counter() - tic, time.process_time() - cpu
    inside = sum(w for _, w, _ in infos)
    # Clarabel's own solve_time can exceed the wall of the enclosing Problem.solve by a few
    # per cent (another clock): clamp it, so that compile = wall in solve() - solver >= 0.
    solve = sum(min(i.solve_time, w) for i, w, _ in infos)
    problems = len({key for _, _, key in infos})
    return {
        "wall": wall, "cpu": cpu, "n": len(infos), "problems": problems, "rounds": rounds[0],
        "compile": inside - solve - checks[1], "solve": solve, "verify": checks[0] + checks[1],
        "other": wall - inside - checks[0],
    }, out  # fmt: skip


def row(task: str, k: int, V: int, mode: str, m: dict[str, float], note: str) -> list[str]:
    return [
        task, str(k), str(V), mode, f"{m['wall']:.2f}", f"{m['cpu']:.2f}",
        f"{int(m['n'])}/{int(m['problems'])}", str(int(m["rounds"])), f"{m['compile']:.2f}",
        f"{m['solve']:.2f}",
        f"{m['verify']:.2f}", f"{m['other']:.2f}",
        f"{1e3 * m['wall'] / max(m['n'], 1):.0f}", note,
    ]  # fmt: skip


def parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="up to 32 vertices, fresh up to 8")
    ap.add_argument("--max-vertices", type=int, default=None, help="default 256 (quick 32)")
    ap.add_argument("--fresh-max-vertices", type=int, default=None, help="default 32 (quick 8)")
    ap.add_argument("--const-max-vertices", type=int, default=None, help="default 8 (quick 4)")
    ap.add_argument("--pervertex-max-vertices", type=int, default=None, help="default all")
    ap.add_argument("--allvert-max-vertices", type=int, default=256, help="default 256")
    ap.add_argument("--min-vertices", type=int, default=2, help="smallest vertex count")
    ap.add_argument("--only", choices=("codesign", "threshold"), default=None)
    ap.add_argument("--iterations", type=int, default=2, help="Algorithm 2 iterations")
    args = ap.parse_args()
    defaults = {  # None: not given (0 is given: that mode is not run)
        "pervertex_max_vertices": 4096,
        "max_vertices": 32 if args.quick else 256,
        "fresh_max_vertices": 8 if args.quick else 32,
        "const_max_vertices": 4 if args.quick else 8,
    }
    for name, value in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    return args


def main() -> None:
    args = parse()
    print(machine_header(
        "co-design and Theorem 1 threshold against the polytope's vertex count (tank chain)",
        "the library (reuse: DPP reuse, vertex conditions batched where it pays) against the "
        "per-vertex build (pervertex) and a fresh compile per solve (fresh, const)",
    ))  # fmt: skip
    noise = wm.UniformNoise(0.05, 0.05)
    rows, scale = [], {}
    k_min = max(1, int(math.log2(args.min_vertices)))
    for k in range(k_min, int(math.log2(args.max_vertices)) + 1):
        plant = wm.plants.tank_chain(k)
        poly = wm.JacobianPolytope.from_box(plant, -np.full(k, np.inf), np.full(k, np.inf))
        V = poly.n_vertices
        modes = ["reuse"] + ["allvert"] * (32 <= V <= args.allvert_max_vertices)
        modes += ["pervertex"] * (V <= args.pervertex_max_vertices)
        modes += ["fresh"] * (V <= args.fresh_max_vertices)
        modes += ["const"] * (V <= args.const_max_vertices)
        design = lambda poly=poly: wm.codesign(  # noqa: E731
            poly, alpha=4.0, iterations=args.iterations, tol=-1.0, progress=False
        )
        d = design() if args.only == "threshold" else None  # one design for every mode
        for mode in modes:
            if d is None or args.only != "threshold":
                m, d = measure(design, mode)
                note = f"beta {d.beta:.4g}, {len(d.history) - 1} it"
                rows.append(row("codesign", k, V, mode, m, note))
                scale[("codesign", mode, V)] = m["cpu"]
            if args.only != "codesign":
                m, th = measure(
                    lambda poly=poly, d=d: wm.detector_threshold(
                        poly, d.gains, noise, progress=False
                    ),
                    mode,
                )
                rows.append(row("threshold", k, V, mode, m, f"threshold {th.threshold:.6g}"))
                scale[("threshold", mode, V)] = m["cpu"]
            print(f"  {V:4d} vertices, {mode}: done", row_text(rows[-1]), flush=True)
    head = ["task", "k", "vertices", "mode", "wall s", "cpu s", "solves/problems", "rounds",
            "compile s", "solve s", "verify s", "other s", "wall ms/solve", "result"]  # fmt: skip
    print(table(head, rows))
    print(scaling(scale))
    print(
        "solves/problems: LMI solves and distinct cvxpy Problems among them (reuse: a "
        "Problem re-solved with new parameter values); rounds: problems handed to the solver "
        "(a constraint-generation solve takes one per round); compile = wall inside "
        "certify.lmi.solve minus the solver's time (cvxpy canonicalisation, parameter "
        "updates); solve = Clarabel's own time; verify = the independent numpy eigenvalue "
        "checks and the working sets' checks at all vertices; other = the rest (building the "
        "problems, sampling the polytope). Wall "
        "columns are wall-clock seconds; the scaling and the ratios below use cpu s. "
        "codesign includes its initial design."
    )
    print(load_line())


def scaling(scale: dict[tuple[str, str, int], float]) -> str:
    """Growth exponent p of cpu ~ vertices^p between the two largest vertex counts."""
    out = []
    for task in ("codesign", "threshold"):
        for mode in ("reuse", "allvert", "pervertex", "fresh", "const"):
            pts = sorted((V, w) for (t, m_, V), w in scale.items() if t == task and m_ == mode)
            if len(pts) >= 2:
                (v0, w0), (v1, w1) = pts[-2], pts[-1]
                p = math.log(w1 / w0) / math.log(v1 / v0)
                out.append(f"{task} {mode}: cpu ~ V^{p:.2f} between {v0} and {v1} vertices")
    ratios = [
        f"{t} {V}: {m_}/reuse {scale[(t, m_, V)] / scale[(t, 'reuse', V)]:.2f}"
        for (t, m_, V) in scale
        if m_ != "reuse"
    ]
    return "scaling: " + "; ".join(out) + "\ncpu ratio " + "; ".join(ratios)


def row_text(r: list[str]) -> str:
    return " ".join(r[4:])


if __name__ == "__main__":
    main()
