"""Execution of a :class:`~wmcasadi.Scenario`: inputs per seed, the CasADi calls before and
during the attack in chunks of bounded size, blow-up and failure handling with a partial
result, and hand-over of every sample to the collector."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import FloatArray, steps_of
from ..exceptions import SimulationError
from ..signals.attacks import ReplayAttack
from ._collect import BatchCollector
from ._diagnose import BLOWUP_BOUND, blowup_error, step_failure_error
from ._loop import CompiledLoop, Layout, as_blocks, quiet_casadi
from ._memory import AHEAD, chunk_steps
from ._rk4loop import Rk4Loop
from .result import SimulationResult
from .scenario import Scenario
from .summary import RunSummary

__all__ = ["run_batch"]


class _Recording:
    """What the replay attacker recorded: ``y_sent`` at the samples it will replay
    (``(B, samples, p)``)."""

    def __init__(self, attack: ReplayAttack, scenario: Scenario, batch: int, p: int) -> None:
        N = scenario.n_steps
        self.start = steps_of(attack.start, scenario.dt, "attack start")
        self.lag = steps_of(attack.effective_lag, scenario.dt, "replay lag")
        self.lo = self.start - self.lag  # first replayed sample
        hi = min(self.start, N - self.lag)  # last replayed sample
        self.samples = np.zeros((batch, hi - self.lo + 1, p))

    def store(self, k0: int, y_sent: FloatArray) -> None:
        """Keep the samples ``k0 .. k0 + L - 1`` (``y_sent`` is ``(B, L, p)``) that will be
        replayed."""
        a, b = max(k0, self.lo), min(k0 + y_sent.shape[1], self.lo + self.samples.shape[1])
        if a < b:
            self.samples[:, a - self.lo : b - self.lo] = y_sent[:, a - k0 : b - k0]

    def replayed(self, k0: int, L: int) -> FloatArray:
        """What the observer receives at the samples ``k0 .. k0 + L - 1`` (all >= start),
        ``(B, L, p)``."""
        return self.samples[:, k0 - self.lag - self.lo : k0 + L - self.lag - self.lo]


class _Inputs:
    """Per-step parameters q of the stacked runs, drawn block by block (docs/simulation.md)."""

    def __init__(
        self, scenario: Scenario, seeds: list[int], lay: Layout, theta: FloatArray | None
    ) -> None:
        self.scenario, self.lay = scenario, lay
        n, m, p = lay.n, lay.m, lay.p
        N1 = scenario.n_steps + 1
        wm = scenario.watermark
        self.anchors: list[Any] = []  # one shared sampler, or one per run (random start)
        if theta is not None:
            self.anchors = [_slicer(theta)]
        elif not wm.random_start:
            self.anchors = [_Ahead(wm.anchor_sampler(N1, scenario.dt), N1)]
        self.noise, self.xi = [], []
        for b, seed in enumerate(seeds):
            # children: noise, watermark samples, watermark start (prefix-stable spawns)
            noise_seq, wm_seq, start_seq = np.random.SeedSequence(seed).spawn(3)
            rng_noise, rng_wm = np.random.default_rng(noise_seq), np.random.default_rng(wm_seq)
            # time-major rows (k, size): the layout of the compiled calls, drawn in one pass
            rows_noise = scenario.noise.rows_sampler(n, p, N1, rng_noise)
            self.noise.append(_Ahead(rows_noise, N1, rows=True))
            self.xi.append(_Ahead(wm.rows_sampler(m, N1, scenario.dt, rng_wm), N1, rows=True))
            if wm.random_start:
                try:
                    rng = np.random.default_rng(start_seq)
                    self.anchors.append(_Ahead(wm.anchor_sampler(N1, scenario.dt, rng), N1))
                except SimulationError as exc:
                    exc.run = b  # run_batch names its seed
                    raise
        self._att = np.zeros((len(seeds), 0, 0))
        self._bufs: dict[tuple[str, int], FloatArray] = {}
        attack = scenario.attack
        self.attack = attack if isinstance(attack, ReplayAttack) else None
        self.start = self.recording = None
        if self.attack is not None:
            self.recording = _Recording(self.attack, scenario, len(seeds), p)
            self.start = self.recording.start

    def block(self, k0: int, L: int) -> Block:
        """The inputs at the samples ``k0 .. k0 + L - 1``; blocks must come in order (the
        draws are consumed as they go)."""
        B, lay, qs = len(self.noise), self.lay, self.lay.q_slices()
        rows = qs["y_par"].stop - qs["du"].start  # du, replace, replaying, y_par
        if self._att.shape[1] < L:
            self._att = np.zeros((B, L, rows))
        att = self._att[:, :L]  # the same memory every block (valid until the next one)
        att[...] = 0.0
        if self.attack is not None and self.recording is not None and self.start is not None:
            a = max(self.start, k0)
            if a < k0 + L:
                t = np.arange(a, k0 + L, dtype=np.float64) * self.scenario.dt
                m = lay.m
                att[:, a - k0 :, :m] = self.attack.offsets(t, m).T[None]
                att[:, a - k0 :, m] = 1.0 if self.attack.replace_input else 0.0
                att[:, a - k0 :, m + 1] = 1.0
                att[:, a - k0 :, m + 2 :] = self.recording.replayed(a, k0 + L - a)
        return Block(
            noise=self._stacked("noise", self.noise, L),
            xi=self._stacked("xi", self.xi, L),
            theta=[f(L) for f in self.anchors],
            attack=att,
        )

    def _stacked(self, name: str, samplers: list[Any], L: int) -> FloatArray:
        """The next ``L`` samples of every run as one ``(B, L, rows)`` array, in memory
        reused by the next block of the same length (the layout of the compiled calls)."""
        first = samplers[0](L)
        key = (name, L)
        buf = self._bufs.get(key)
        if buf is None or buf.shape[2] != first.shape[1]:
            buf = self._bufs[key] = np.empty((len(samplers), L, first.shape[1]))
        buf[0] = first
        for b in range(1, len(samplers)):
            buf[b] = samplers[b](L)
        return buf


@dataclass(frozen=True)
class Block:
    """The inputs of ``L`` samples of ``B`` runs, each ``(L, rows)`` (time-major per run, the
    memory layout of a run's column-major ``(rows, L)`` in CasADi).

    Attributes
    ----------
    noise : ndarray, shape (B, L, n + p)
        Per run: omega and nu.
    xi : ndarray, shape (B, L, m)
        Per run: the watermark samples.
    theta : list of ndarray, shape (L, n_theta)
        Per run, or one shared by all runs: the watermark generator's anchors.
    attack : ndarray, shape (B, L, 2 m + 2 ... )
        du, replace, replaying and the replayed y of every run.
    """

    noise: FloatArray
    xi: FloatArray
    theta: list[FloatArray]
    attack: FloatArray

    def theta_of(self, b: int) -> FloatArray:
        """Run ``b``'s anchors."""
        return self.theta[b if len(self.theta) > 1 else 0]

    def thetas(self, L: int) -> FloatArray:
        """The first ``L`` anchors of every run, ``(B, L, n_theta)``."""
        return np.stack([self.theta_of(b)[:L] for b in range(self.attack.shape[0])])

    def q_at(self, j: int) -> FloatArray:
        """q of every run at the block's sample ``j``, ``(B, n_q)``."""
        return self.sub(j).q()[:, 0]

    def sub(self, j: int) -> Block:
        """The block of the single sample ``j``."""
        return Block(
            noise=self.noise[:, j : j + 1],
            xi=self.xi[:, j : j + 1],
            theta=[a[j : j + 1] for a in self.theta],
            attack=self.attack[:, j : j + 1],
        )

    def q(self) -> FloatArray:
        """The per-step parameter vectors q of every run, ``(B, L, n_q)`` (the q order of
        :class:`~._loop.Layout`: omega, nu, xi, du, replace, replaying, y_replayed, theta)."""
        B, L = self.attack.shape[:2]
        theta = np.stack([self.theta_of(b) for b in range(B)])
        return np.concatenate([self.noise, self.xi, self.attack, theta], axis=2)


class _Ahead:
    """A block sampler drawn ahead, time-major: ``take`` (``k -> (rows, k)``, or ``(k,
    rows)`` with ``rows=True``) is called for at least :data:`AHEAD` samples at a time (never
    beyond ``total``) and its draws kept as ``(samples, rows)``, so that short chunks cost
    few Python calls and contiguous copies.  The samplers are prefix-stable (time-major
    draws), so the values are the same."""

    def __init__(self, take: Any, total: int, *, rows: bool = False) -> None:
        self._take, self._left, self._rows = take, total, rows
        self._buf = np.zeros((0, 0))
        self._pos = 0

    def __call__(self, k: int) -> FloatArray:
        """The next ``k`` samples, ``(k, rows)``."""
        have = self._buf.shape[0] - self._pos
        if have == 0 and k >= AHEAD // 4 and self._rows:  # a long block: no copy to keep
            self._left -= k
            return self._take(k)
        if k > have:
            n = min(max(k - have, AHEAD), self._left)
            new = self._take(n) if self._rows else _time_major(self._take(n))
            self._left -= n
            rest = self._buf[self._pos :]
            self._buf = new if rest.shape[0] == 0 else np.concatenate([rest, new])
            self._pos = 0
        out = self._buf[self._pos : self._pos + k]
        self._pos += k
        return out


def _time_major(block: Any) -> FloatArray:
    """A ``(rows, n)`` block (the anchors; noise and watermark come time-major through
    their ``rows_sampler``) as one ``(n, rows)`` array, in one copy."""
    return np.ascontiguousarray(np.asarray(block, dtype=np.float64).T)


def _slicer(values: FloatArray) -> Any:
    """Blocks ``(k, rows)`` of precomputed ``(rows, N)`` values, in order."""
    pos = 0

    def take(k: int) -> FloatArray:
        nonlocal pos
        pos += k
        return values[:, pos - k : pos].T

    return take


def run_batch(
    scenario: Scenario, seeds: list[int], theta: FloatArray | None, *, traces: bool = True
) -> list[SimulationResult] | list[RunSummary]:
    """Simulate the stacked runs of ``seeds`` (``theta``: the watermark's anchors, or None to
    integrate them here); full results, or with ``traces=False`` g and the statistics only
    (a failure then carries no partial result).  A failure names the run's seed."""
    try:
        return _BatchRun(scenario, seeds, theta, traces).run()
    except SimulationError as exc:
        run = exc.run
        if run is None or len(seeds) == 1:
            raise
        err = SimulationError(f"{exc} [run {run} of this batch is seed {seeds[run]}]")
        err.run, err.partial = run, exc.partial
        raise err from None  # the message already holds everything


class _BatchRun:
    """One stacked batch: phases before and during the attack, each in chunks."""

    def __init__(
        self, scenario: Scenario, seeds: list[int], theta: FloatArray | None, traces: bool
    ) -> None:
        self.scenario, self.seeds = scenario, seeds
        self.B = len(seeds)
        self.loop: CompiledLoop | Rk4Loop = scenario.compiled(self.B)
        self.lay = self.loop.layout
        self.inputs = _Inputs(scenario, seeds, self.lay, theta)
        extra = {}
        if isinstance(self.loop, Rk4Loop):  # say where the fast path ran (C or the VM)
            solver = self.loop.solver
            extra = {"rk4_backend": solver.backend, "rk4_note": solver.note,
                     "rk4_vector_math": solver.vector_math}  # fmt: skip
        self.collector = BatchCollector(scenario, self.lay, self.B, extra, traces=traces)
        # a summary without a box needs no states: the fast path keeps only g's inputs
        self.lean = not traces and scenario.box is None

    def run(self) -> list[SimulationResult] | list[RunSummary]:
        sc, lay = self.scenario, self.lay
        N = sc.n_steps
        start = N if self.inputs.start is None else self.inputs.start
        C = self.loop.steps if isinstance(self.loop, Rk4Loop) else chunk_steps(self.B, N)
        S = np.tile(np.concatenate([sc.x0, sc.xhat0]), (self.B, 1))  # (B, n_s)
        for a, b in ((0, start), (start, N)):
            for k0 in range(a, b, C):
                L = min(C, b - k0)
                blk = self.inputs.block(k0, L)
                if k0 == start and self.inputs.recording is not None:
                    # the sample sent at `start` ends the recording (replayed at most at N)
                    y = self._outputs(S, blk.q_at(0))[:, lay.out_slices()["y_sent"]]
                    self.inputs.recording.store(start, y[:, None])
                S = self._chunk(S, blk, k0)
        self._finish(S, self.inputs.block(N, 1).q_at(0))
        if not self.collector.traces:
            return self.collector.summaries(self.seeds)
        return self.collector.results(self.seeds)

    def _outputs(self, S: FloatArray, q: FloatArray) -> FloatArray:
        """Sample-time outputs of the B runs at states ``S`` ``(B, n_s)``, inputs ``q``
        ``(B, n_q)``: ``(B, n_out)``."""
        out = self.loop.outputs(S.reshape(-1), q.reshape(-1))
        return as_blocks(out, self.B).reshape(self.B, -1)

    def _finish(self, S: FloatArray, q: FloatArray, *, warn: bool = True) -> None:
        """Add the last sample (state S, inputs q); its energy increment is not used."""
        out = np.concatenate([np.zeros((self.B, 1)), self._outputs(S, q)], axis=1)
        theta = q[:, self.lay.q_slices()["theta"]]
        self.collector.add(S, S[:, None, :][:, :0], out[:, None], theta[:, None], last=True)

    def _chunk(self, S: FloatArray, blk: Block, k0: int) -> FloatArray:
        """Steps ``k0 .. k0 + L - 1`` in compiled calls; returns the state at ``k0 + L``."""
        if isinstance(self.loop, Rk4Loop) and self.lean:
            lean = self.loop.advance_lean(S, blk, BLOWUP_BOUND)
            if lean is not None:
                self.collector.add_lean(lean.increments, lean.xi)
                if self.inputs.recording is not None and self.inputs.start is not None:
                    if k0 < self.inputs.start:
                        self.inputs.recording.store(k0, lean.y_sent)
                return lean.final
            # a blow-up in this chunk: the full outputs again, located and raised below
        if isinstance(self.loop, Rk4Loop):
            after, out = self.loop.advance(S, blk)
        else:
            Q = blk.q()
            try:
                with quiet_casadi():
                    after, out = self.loop.advance(S, Q)
            except RuntimeError:
                self._step_by_step(S, blk, k0)
                raise  # _step_by_step always raises; keeps type checkers informed
        self._hand_over(S, after, out, blk, k0)
        return after[:, -1].copy()

    def _hand_over(
        self, S: FloatArray, after: FloatArray, out: FloatArray, blk: Block, k0: int
    ) -> None:
        """Give the samples ``k0 ..`` to the collector and the recorder: ``S`` ``(B, n_s)`` at
        ``k0``, ``after`` ``(B, L, n_s)`` the states after each step; stop at a blow-up."""
        hi, lo = after.max(), after.min()  # NaN propagates: one pass, no temporaries
        if not (hi <= BLOWUP_BOUND and lo >= -BLOWUP_BOUND):
            bad = ~np.isfinite(after) | (np.abs(after) > BLOWUP_BOUND)
            where = np.argwhere(bad)
            run, j, i = where[np.argmin(where[:, 1])]
            # samples k0 .. k0 + j are good; k0 + j + 1 is the first bad one
            self._give(S, after[:, : max(j - 1, 0)], out[:, :j], blk, k0)
            err = blowup_error(self.scenario, int(run), int(i), k0 + j + 1, after[run, j, i])
            self._raise(err, S if j == 0 else after[:, j - 1], blk.q_at(j))
        self._give(S, after[:, :-1], out, blk, k0)

    def _give(self, S: FloatArray, later: FloatArray, out: FloatArray, blk: Block, k0: int) -> None:
        """Samples ``k0 .. k0 + L - 1``: states ``S`` then ``later`` (``(B, L - 1, n_s)``)."""
        L = out.shape[1]
        if L == 0:
            return
        theta = blk.thetas(L) if self.collector.traces else None
        self.collector.add(S, later, out, theta)
        if self.inputs.recording is not None and self.inputs.start is not None:
            if k0 < self.inputs.start:
                ys = self.lay.out_slices()["y_sent"]
                self.inputs.recording.store(k0, out[:, :, 1 + ys.start : 1 + ys.stop])

    def _step_by_step(self, S: FloatArray, blk: Block, k0: int) -> None:
        """Re-run a failed chunk step by step, keep what succeeded, raise the diagnosis."""
        assert isinstance(self.loop, CompiledLoop)  # only CVODES fails inside a call
        L = blk.attack.shape[1]
        for j in range(L):
            q = blk.q_at(j)
            try:
                with quiet_casadi():
                    S_next, out = self.loop.step(S.reshape(-1), q.reshape(-1))
            except RuntimeError:
                err = step_failure_error(self.loop, self.scenario, S, q, k0 + j)
                self._raise(err, S, q)
            S_next_b = as_blocks(S_next, self.B).reshape(self.B, 1, -1)
            out_b = as_blocks(out, self.B).reshape(self.B, 1, -1)
            self._hand_over(S, S_next_b, out_b, blk.sub(j), k0 + j)
            S = S_next_b[:, 0]
        err = SimulationError(
            f"CVODES failed between t = {k0 * self.scenario.dt:g} s and "
            f"{(k0 + L) * self.scenario.dt:g} s ({self.loop.solver.describe()}) but "
            "not when stepping alone"
        )
        self._raise(err, S, self.inputs.block(k0 + L, 1).q_at(0))

    def _raise(self, err: SimulationError, S: FloatArray, q: FloatArray) -> Any:
        """Attach the partial result up to the last good sample (state S, inputs q)."""
        self._finish(S, q)
        if self.collector.traces:
            partial = self.collector.results(self.seeds, warn=False)
            err.partial = partial[err.run if err.run is not None else 0]
        raise err from None  # CasADi's exception text is the stack of Function calls
