"""Monte-Carlo batches of closed-loop runs: seeded, chunked, stored as they finish, resumable.

``wm.monte_carlo(scenario, runs, seed=...)`` simulates ``runs`` independent runs (run ``i``
with seed ``run_seed(seed, i)``, reproducible alone with ``wm.simulate``), in chunks of
``chunk_size`` stacked runs spread over an executor, writes each finished chunk's records to
a store in one transaction and returns a :class:`~wmcasadi.MonteCarloResult`
(docs/montecarlo.md).
"""

from __future__ import annotations

import os
import pickle
import time
import warnings
from collections.abc import Iterable, Sequence
from concurrent.futures import BrokenExecutor, Executor, Future, ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Any

from tqdm.auto import tqdm

from .._validation import as_real, check_int, check_seed, check_type
from ..exceptions import InvalidInputError, WmcasadiError
from ..simulation.scenario import Scenario
from .executors import ChunkOutput, ChunkTask, resolve_executor, run_chunk, shutdown_pool
from .fingerprint import scenario_fingerprint
from .records import DetectionWindows, RunRecord
from .result import MonteCarloResult
from .seeds import EVALUATION, run_seed
from .store import RunStore, open_store

__all__ = [
    "monte_carlo",
    "WorkerCrashError",
    "DEFAULT_CHUNK_SIZE",
    "RK4_CHUNK_SIZE",
    "default_chunk_size",
    "plan_chunks",
]

#: Most runs stacked per chunk on CVODES: 25-30 % less CPU per run than 16 on the robot, as
#: fast as 128 (benchmarks/bench_cvodes.py; docs/montecarlo.md).
DEFAULT_CHUNK_SIZE = 64

#: Chunks a default batch is split into at least (when there are as many runs; equal chunks
#: may make it one less), so that both cores work.
MIN_CHUNKS = 4

#: Runs per chunk on the RK4 fast path: runs do not share a step size there, and a chunk's
#: fixed costs (task, store transaction) are larger than its runs' below 64.
RK4_CHUNK_SIZE = 64


class WorkerCrashError(WmcasadiError, RuntimeError):
    """A worker process died; the finished runs are in the store, run again to resume."""


def default_chunk_size(runs: int) -> int:
    """The CVODES chunk size of a batch of ``runs`` runs: ``n = max(ceil(runs / 64),
    min(runs, MIN_CHUNKS))`` equal chunks of ``ceil(runs / n)`` runs.  A short last chunk
    is padded to the size (one compiled loop serves), so equal chunks waste at most one run
    per chunk: 1000 runs are 16 chunks of 63 (8 padded), not 15 of 64 and one of 40 (24)."""
    n = max(-(-runs // DEFAULT_CHUNK_SIZE), min(runs, MIN_CHUNKS), 1)
    return max(1, -(-runs // n))


def plan_chunks(runs: int, chunk_size: int, done: Iterable[int]) -> list[tuple[int, ...]]:
    """The runs still to do, grouped by the fixed chunks ``[j c, (j + 1) c)``.

    Chunks are fixed by index, not by what is left, so that a resumed batch stacks the same
    runs together as an uninterrupted one and gives the same numbers bit for bit.
    """
    finished = set(done)
    chunks = []
    for lo in range(0, runs, chunk_size):
        todo = tuple(i for i in range(lo, min(lo + chunk_size, runs)) if i not in finished)
        if todo:
            chunks.append(todo)
    return chunks


def _threshold(scenario: Scenario, threshold: Any) -> tuple[Scenario, str, dict[str, Any]]:
    """The scenario with the threshold in force, its kind and details."""
    if threshold is None:
        return scenario, "scenario", {}
    if hasattr(threshold, "kind") and hasattr(threshold, "value"):
        value, kind = threshold.value, str(threshold.kind)
        details = dict(getattr(threshold, "details", {}) or {})
    else:
        value, kind, details = as_real("threshold", threshold), "custom", {}
    return replace(scenario, detector=scenario.detector.with_threshold(value)), kind, details


def monte_carlo(
    scenario: Scenario,
    runs: int,
    *,
    seed: int,
    executor: Any = None,
    store: Any = None,
    progress: bool = True,
    workers: int | None = None,
    chunk_size: int | None = None,
    threshold: Any = None,
    keep_traces: Sequence[int] = (),
    windows: DetectionWindows | None = None,
    seed_stream: int = EVALUATION,
    level: float = 0.95,
) -> MonteCarloResult:
    """Run ``runs`` seeded closed loops of ``scenario`` and summarise them.

    Parameters
    ----------
    scenario : Scenario
        What to simulate; its detector threshold applies unless ``threshold`` is given.
    runs : int
        Number of runs (indices ``0..runs-1``).
    seed : int
        Master seed; run ``i`` uses ``run_seed(seed, i, seed_stream)``
        (``SeedSequence(seed, spawn_key=(seed_stream, i))``), recorded in its record.
    executor : None, "process", "serial", "dask" or concurrent.futures.Executor
        Default (None, "process"): a local process pool on all cores (``workers``).
        "serial" runs in this process; "dask" starts a local Dask cluster; an Executor
        (e.g. ``dask.distributed.Client(...).get_executor()``) is used as given.
    store : None, str, Path or RunStore
        None keeps the records in memory; a path is an SQLite file: every finished chunk
        is written in one transaction, and calling again with the same store skips the
        stored runs (an interrupted batch resumes).  A store of another scenario or seed is
        refused (:class:`~wmcasadi.experiments.store.StoreMismatchError`).
    progress : bool
        tqdm bar with the runs done and the current detection rate.
    workers : int, optional
        Processes of the default pool or of "dask" (default: all cores).
    chunk_size : int, optional
        Runs per stacked batch (default :func:`default_chunk_size`, :data:`RK4_CHUNK_SIZE`
        with ``integrator="rk4"``, or the store's).
    threshold : float or Threshold, optional
        Threshold of the statistics (a :class:`~wmcasadi.experiments.thresholds.Threshold`
        names its kind); the scenario's detector threshold otherwise.
    keep_traces : sequence of int
        Runs whose full :class:`~wmcasadi.SimulationResult` is kept (``result.traces``; in a
        SQLite store as npz files in ``<store>.traces/``).
    windows : DetectionWindows, optional
        Windows of D; default :meth:`DetectionWindows.for_scenario` (the paper's [20, 69]
        and [70, 100] for its protocol).
    seed_stream : int
        Spawn-key branch of the seeds (0: evaluation; 1 is used for calibration).
    level : float
        Confidence level of the intervals.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    WorkerCrashError
        A worker process died; what finished is stored, and the same call resumes.
    StoreMismatchError
        The store holds runs of another scenario, seed or chunk size.

    Warns
    -----
    UserWarning
        Once, if some runs left the scenario's box (the certificates say nothing there).
    """
    tic = time.perf_counter()
    check_type(
        "scenario", scenario, Scenario, "a wmcasadi.Scenario (e.g. wm.Scenario(plant, gains, ...))"
    )
    runs = check_int("runs", runs)
    seed = check_seed(seed)
    if chunk_size is not None:
        chunk_size = check_int("chunk_size", chunk_size)
    keep = tuple(sorted({check_int("keep_traces", i, minimum=0) for i in keep_traces}))
    if keep and keep[-1] >= runs:
        raise InvalidInputError(
            f"keep_traces must hold run indices in [0, {runs}) (runs = {runs}); got {keep[-1]}"
        )
    if getattr(scenario, "trace_points", None) is not None:
        raise InvalidInputError(
            f"monte_carlo needs every sample of g for its run records (any threshold "
            f"afterwards); got a scenario with trace_points={scenario.trace_points}: use "
            "dataclasses.replace(scenario, trace_points=None)"
        )
    scenario, kind, details = _threshold(scenario, threshold)
    if windows is not None:
        check_type("windows", windows, DetectionWindows, "a wmcasadi.DetectionWindows or None")
    windows = windows or DetectionWindows.for_scenario(scenario)
    fp, desc = scenario_fingerprint(scenario, seed=seed, stream=seed_stream, windows=windows)
    rk4 = getattr(scenario, "integrator", "cvodes") == "rk4"
    default = RK4_CHUNK_SIZE if rk4 else default_chunk_size(runs)
    st = open_store(store, default)
    owned = store is None or isinstance(store, str | os.PathLike)  # a caller's store stays open
    try:
        size = st.bind(fp, desc, chunk_size)
        _fill(st, scenario, runs, seed, seed_stream, size, windows, keep,
              executor, workers, progress)  # fmt: skip
        records = st.records(range(runs))
        traces = st.traces(keep)
    finally:
        if owned:
            st.close()
    left = sum(r.left_box for r in records)
    if left:
        warnings.warn(
            f"{left} of {runs} runs left the certificate's state box; outside it the "
            "certificates (and the theoretical threshold) say nothing (see record.left_box)",
            UserWarning,
            stacklevel=2,
        )
    return MonteCarloResult.build(
        records,
        scenario.detector.threshold,
        kind,
        level=level,
        seed=seed,
        fingerprint=fp,
        settings=scenario.settings(),
        windows=windows,
        chunk_size=size,
        store=st.location,
        threshold_details=details,
        seconds=time.perf_counter() - tic,
        traces=traces,
    )


def _fill(
    st: RunStore,
    scenario: Scenario,
    runs: int,
    seed: int,
    stream: int,
    size: int,
    windows: DetectionWindows,
    keep: tuple[int, ...],
    executor: Any,
    workers: int | None,
    progress: bool,
) -> None:
    """Simulate the runs missing from the store, storing each chunk as it finishes."""
    done = st.finished()
    chunks = plan_chunks(runs, size, done)
    if not chunks:
        return
    blob = pickle.dumps(scenario, protocol=pickle.HIGHEST_PROTOCOL)  # Scenario pickles
    tasks = [
        ChunkTask(blob, c, tuple(run_seed(seed, i, stream) for i in c), size, windows,
                  tuple(i for i in c if i in keep))
        for c in chunks
    ]  # fmt: skip
    threshold = scenario.detector.threshold
    previous = st.records(i for i in done if i < runs)
    bar = _Progress(runs, previous, threshold, progress)
    if getattr(scenario, "integrator", "cvodes") == "rk4":
        # build (and compile) the fast path's loop once, here: forked workers inherit it,
        # other workers load the library from the disk cache instead of each compiling it
        scenario.compiled(size)
    pool, close = resolve_executor(executor, workers)
    try:
        if pool is None:
            for task in tasks:
                bar.update(_store(st, run_chunk(task)))
        else:
            _fill_parallel(st, pool, tasks, bar)
    except BaseException:
        if close is not None and isinstance(pool, ProcessPoolExecutor):
            shutdown_pool(pool, cancel=True)  # stop now, not after the chunks in flight
            close = None
        raise
    finally:
        bar.close()
        if close is not None:
            close()


def _fill_parallel(st: RunStore, pool: Executor, tasks: list[ChunkTask], bar: _Progress) -> None:
    futures: list[Future[ChunkOutput]] = [pool.submit(run_chunk, t) for t in tasks]
    try:
        for fut in as_completed(futures):
            bar.update(_store(st, fut.result()))
    except BrokenExecutor as exc:  # a process pool whose worker died
        where = st.location or "memory (pass store=PATH to keep finished runs)"
        raise WorkerCrashError(
            f"a worker process died ({exc}); {len(st.finished())} runs are stored in "
            f"{where}: run the same call again with the same store to resume"
        ) from exc
    finally:
        for fut in futures:
            fut.cancel()


def _store(st: RunStore, out: ChunkOutput) -> tuple[RunRecord, ...]:
    st.add(out.records, out.traces)
    return out.records


class _Progress:
    """tqdm bar of the runs done with the running (strict) detection rate."""

    def __init__(
        self, runs: int, previous: Sequence[RunRecord], threshold: float | None, show: bool
    ) -> None:
        self.threshold = threshold
        self.n = 0
        self.detected = 0
        self.bar = tqdm(total=runs, unit="run", desc="monte carlo", disable=not show,
                        dynamic_ncols=True)  # fmt: skip
        self.update(previous)

    def update(self, records: Iterable[RunRecord]) -> None:
        k = 0
        for r in records:
            _, fa, delay = r.alarms_at(self.threshold)
            self.detected += int(delay is not None and not fa)
            k += 1
        self.n += k
        if k:
            self.bar.update(k)
            self.bar.set_postfix(detection=f"{self.detected / self.n:.3f}", refresh=False)

    def close(self) -> None:
        self.bar.close()
