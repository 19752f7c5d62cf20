"""Where Monte-Carlo chunks run: a local process pool, in-process, or any Executor (Dask).

A chunk is a handful of runs simulated as one stacked batch (``simulate_batch``), so the
stacking still pays inside each worker.  Work travels as a :class:`ChunkTask` holding the
scenario pickled to bytes (a Scenario pickles its plant as CasADi's serialised expression)
and comes back
as a :class:`ChunkOutput` of run records (and the full results asked for).  Any
``concurrent.futures.Executor`` works, e.g. ``dask.distributed.Client(...).get_executor()``;
dask is imported here only, lazily (``pip install "wmcasadi[dask]"``).
"""

from __future__ import annotations

import os
import pickle
import signal
import threading
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from ..exceptions import InvalidInputError
from ..simulation.result import SimulationResult
from ..simulation.scenario import Scenario
from ..simulation.simulate import simulate_batch, summarise_batch
from .records import DetectionWindows, RunRecord, records_from_results

__all__ = [
    "ChunkTask",
    "ChunkOutput",
    "run_chunk",
    "resolve_executor",
    "dask_executor",
    "EXECUTORS",
]

#: Names accepted by ``executor=`` (besides an Executor instance).
EXECUTORS = ("process", "serial", "dask")


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of runs for a worker.

    Attributes
    ----------
    scenario : bytes
        The pickled scenario.
    indices, seeds : tuple of int
        Run numbers and their seeds.
    batch_size : int
        Stacked batch size (the chunk size: a short chunk is padded, one compiled size).
    windows : DetectionWindows
        Windows of D and of max g before/after.
    keep : tuple of int
        Indices whose full :class:`~wmcasadi.SimulationResult` is sent back.
    """

    scenario: bytes
    indices: tuple[int, ...]
    seeds: tuple[int, ...]
    batch_size: int
    windows: DetectionWindows
    keep: tuple[int, ...] = ()


@dataclass(frozen=True)
class ChunkOutput:
    """Records of a chunk (in the order of its indices) and the kept full results."""

    records: tuple[RunRecord, ...]
    traces: dict[int, SimulationResult]


#: CasADi's compiled loops are not safe to call from concurrent threads (two Dask worker
#: threads in one process crashed): chunks in one process run one at a time.
_CASADI_LOCK = threading.Lock()


@lru_cache(maxsize=4)
def _scenario(blob: bytes) -> Scenario:
    # Per-process memo keyed by the bytes themselves: a worker compiles the CVODES loop of a
    # scenario once, not once per chunk.  Same bytes, same scenario: no behaviour depends on it.
    scenario = pickle.loads(blob)  # noqa: S301 - bytes from the calling monte_carlo
    if not isinstance(scenario, Scenario):
        raise InvalidInputError(f"a chunk task must carry a Scenario; got {type(scenario)}")
    return scenario


def run_chunk(task: ChunkTask) -> ChunkOutput:
    """Simulate one chunk (in a worker) and summarise every run as a :class:`RunRecord`.

    Box-exit warnings are silenced here, one per run would flood the console: ``left_box``
    is in every record, and :func:`~wmcasadi.monte_carlo` warns once with the count.  Chunks
    of one process run one at a time (threaded executors get no parallelism, but no crash):
    use process workers with one thread each.
    """
    with _CASADI_LOCK, warnings.catch_warnings():
        scenario = _scenario(task.scenario)
        warnings.simplefilter("ignore", UserWarning)
        # without kept traces, g and the statistics suffice for the records (same numbers)
        simulate = simulate_batch if task.keep else summarise_batch
        results: Sequence[Any] = simulate(scenario, list(task.seeds), batch_size=task.batch_size)
    records = records_from_results(results, task.indices, task.windows)
    keep = set(task.keep)
    traces = {i: r for i, r in zip(task.indices, results, strict=True) if i in keep}
    return ChunkOutput(records=records, traces=traces)


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group; the parent handles it (stores what finished,
    # stops the pool), so the workers should not die with tracebacks of their own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def default_workers() -> int:
    """Cores available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def dask_executor(
    workers: int | None = None, **cluster_options: Any
) -> tuple[Executor, Callable[[], None]]:
    """A local Dask cluster's executor and the function that closes it.

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: all cores), one thread each.
    **cluster_options
        Passed to ``dask.distributed.LocalCluster`` (e.g. ``processes=False``).

    Raises
    ------
    ModuleNotFoundError
        Without dask; the message gives the pip command.
    """
    try:
        from dask.distributed import Client, LocalCluster
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(
            "executor='dask' needs dask.distributed: pip install \"wmcasadi[dask]\""
        ) from exc
    opts: dict[str, Any] = {
        "n_workers": workers or default_workers(),
        "threads_per_worker": 1,
        "dashboard_address": None,
    }
    opts.update(cluster_options)
    cluster = LocalCluster(**opts)
    client = Client(cluster)

    def close() -> None:
        client.close()
        cluster.close()

    return client.get_executor(), close


def resolve_executor(
    executor: Any, workers: int | None
) -> tuple[Executor | None, Callable[[], None] | None]:
    """``(executor or None for in-process, closer of an executor made here or None)``."""
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise InvalidInputError(f"workers must be an integer >= 1; got {workers!r}")
    if executor is None or executor == "process":
        pool = ProcessPoolExecutor(
            max_workers=workers or default_workers(), initializer=_ignore_sigint
        )
        return pool, lambda: shutdown_pool(pool, cancel=False)
    if executor == "serial":
        return None, None
    if executor == "dask":
        return dask_executor(workers)
    if isinstance(executor, Executor) or all(hasattr(executor, a) for a in ("submit", "shutdown")):
        return executor, None
    raise InvalidInputError(
        f"executor must be one of {EXECUTORS}, None or a concurrent.futures.Executor; "
        f"got {executor!r}"
    )


def shutdown_pool(pool: Executor, *, cancel: bool) -> None:
    """Shut a pool down; with ``cancel`` drop queued chunks and stop running workers now
    (an interrupted batch should stop, not finish its chunks in flight)."""
    if cancel and isinstance(pool, ProcessPoolExecutor):
        terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        procs = list(getattr(pool, "_processes", {}).values())
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join(timeout=10)
        # A worker killed in the middle of sending a result leaves a partial message, and
        # the pool's manager thread then blocks reading it forever (the interpreter joins
        # that thread at exit: Ctrl-C would hang). With the workers dead, closing the
        # parent's copy of the write end makes that read end in EOF, which the manager
        # treats as a broken pool and exits.
        writer = getattr(getattr(pool, "_result_queue", None), "_writer", None)
        if writer is not None:
            writer.close()
    pool.shutdown(wait=not cancel, cancel_futures=cancel)
