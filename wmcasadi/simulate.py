"""Closed-loop simulation on CVODES: plant, observer, watermark, replay attack, detector.

The loop (paper eqs. plant, observer, controller, watermark, detector) is integrated by
CVODES restarted at every sample step and chained inside CasADi by ``mapaccum``; a run
without attack is one CasADi call, a run with a replay attack two (before and during the
attack, since the replayed data are the first call's output).  A batch of runs is one
stacked state in the same calls.  See docs/simulation.md.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._loop import METHODS, CompiledLoop, LoopCache, as_blocks, as_stacked, solver_settings
from ._result import SimulationResult
from ._validation import FloatArray, as_vector, check_positive
from .attacks import Attack, NoAttack, ReplayAttack, steps_of
from .detector import ResidualEnergyDetector
from .exceptions import InvalidInputError, SimulationError
from .gains import Gains
from .noise import Noise, UniformNoise
from .plant import Plant
from .watermarks import NoWatermark, Watermark

__all__ = ["Scenario", "simulate", "simulate_batch"]

#: States whose magnitude exceeds this are reported as a blow-up.
BLOWUP_BOUND = 1e8


@dataclass(frozen=True, eq=False)
class Scenario:
    """Everything that defines a closed-loop run except the seed.

    Parameters
    ----------
    plant : Plant
        The plant (shared with the design).
    gains : Gains
        K, L, G of ``u = -K xhat + G xi`` and the observer.
    t_final : float
        Horizon in seconds (a multiple of ``dt``).
    dt : float
        Sample step: sensor sampling, noise and watermark samples are held over it, and
        CVODES is restarted at every step.
    watermark : Watermark
        xi(t); default none.
    attack : Attack
        Default none; see :class:`~wmcasadi.ReplayAttack`.
    detector : ResidualEnergyDetector
        Window sigma and threshold.
    noise : Noise
        Default uniform in [-0.05, 0.05] per component (the paper's bounds).
    x0, xhat0 : array_like, shape (n,), optional
        Initial plant and observer states; default 0 and ``xhat0 = x0`` (the observer in
        steady state at 0, Assumption 2).
    box : (lower, upper) or object with ``.lower``, ``.upper``, optional
        State box of the certificates (e.g. a JacobianPolytope); x and xhat are checked.
    rtol, atol : float
        CVODES tolerances.
    method : {"adams", "bdf"}
        CVODES method (Adams with functional iteration suits non-stiff loops and batches).
    solver_options : mapping, optional
        Extra CVODES options (e.g. ``{"max_num_steps": 20000}``).
    cache : LoopCache
        Compiled loops; kept by ``dataclasses.replace``.

    Raises
    ------
    InvalidInputError
        For any inconsistent setting (non-positive dt, window longer than the horizon,
        attack outside the run, ...); the message says what to change.
    DimensionError
        Gains, initial states or box of the wrong size.
    """

    plant: Plant
    gains: Gains
    t_final: float = 100.0
    dt: float = 0.01
    watermark: Watermark = field(default_factory=NoWatermark)
    attack: Attack = field(default_factory=NoAttack)
    detector: ResidualEnergyDetector = field(default_factory=ResidualEnergyDetector)
    noise: Noise = field(default_factory=UniformNoise)
    x0: Any = None
    xhat0: Any = None
    box: Any = None
    rtol: float = 1e-6
    atol: float = 1e-8
    method: str = "adams"
    solver_options: Mapping[str, Any] | None = None
    cache: LoopCache = field(default_factory=LoopCache, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.plant, Plant):
            raise InvalidInputError(f"plant must be a wmcasadi.Plant; got {type(self.plant)}")
        if not isinstance(self.gains, Gains):
            raise InvalidInputError(f"gains must be a wmcasadi.Gains; got {type(self.gains)}")
        n, m, p = self.plant.n_states, self.plant.n_inputs, self.plant.n_outputs
        self.gains.check_plant(n, m, p)
        check_positive("dt", self.dt)
        check_positive("t_final", self.t_final)
        steps_of(self.t_final, self.dt, "t_final")
        if self.detector.window > self.t_final:
            raise InvalidInputError(
                f"detector window = {self.detector.window} s is longer than the horizon "
                f"t_final = {self.t_final} s; shorten the window or lengthen the run"
            )
        self.detector.window_steps(self.dt)
        self.attack.check(self.t_final, self.dt, m)
        self.watermark.check(m, self.dt)
        check_positive("rtol", self.rtol)
        check_positive("atol", self.atol)
        if self.method not in METHODS:
            raise InvalidInputError(f"method must be one of {METHODS}; got {self.method!r}")
        x0 = np.zeros(n) if self.x0 is None else as_vector("x0", self.x0, n)
        xhat0 = x0.copy() if self.xhat0 is None else as_vector("xhat0", self.xhat0, n)
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "xhat0", xhat0)
        if self.box is not None:
            lower, upper = (
                (self.box.lower, self.box.upper) if hasattr(self.box, "lower") else self.box
            )
            lo = as_vector("box lower", lower, n, allow_inf=True)
            up = as_vector("box upper", upper, n, allow_inf=True)
            if np.any(lo > up):
                raise InvalidInputError(f"box lower {lo} exceeds upper {up}")
            object.__setattr__(self, "box", (lo, up))

    @property
    def n_steps(self) -> int:
        """Number of sample steps N = t_final / dt."""
        return steps_of(self.t_final, self.dt, "t_final")

    def compiled(self, batch_size: int = 1) -> CompiledLoop:
        """The compiled CVODES loop for ``batch_size`` stacked runs (cached)."""
        solver = solver_settings(self.rtol, self.atol, self.method, self.solver_options)
        return self.cache.get(self.plant, self.gains, self.watermark, self.dt, solver, batch_size)

    def settings(self) -> dict[str, Any]:
        """JSON-able description stored in every result."""
        box = None if self.box is None else [b.tolist() for b in self.box]
        return {
            "plant": self.plant.name,
            "state_names": list(self.plant.state_names),
            "gains": self.gains.to_dict(),
            "t_final": self.t_final,
            "dt": self.dt,
            "watermark": self.watermark.to_dict(),
            "attack": self.attack.to_dict(),
            "detector": self.detector.to_dict(),
            "noise": self.noise.to_dict(),
            "x0": np.asarray(self.x0).tolist(),
            "xhat0": np.asarray(self.xhat0).tolist(),
            "box": [[float(v) for v in b] for b in box] if box else None,
            "rtol": self.rtol,
            "atol": self.atol,
            "method": self.method,
            "solver_options": dict(self.solver_options or {}),
        }


def simulate(scenario: Scenario, *, seed: int = 0) -> SimulationResult:
    """Run one closed loop.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    seed : int
        Seed of the noise and of a random watermark (``numpy.random.SeedSequence``);
        the same seed gives bit-identical results.

    Returns
    -------
    SimulationResult
        Time-last arrays on the sample grid, g, alarms, box check.

    Raises
    ------
    SimulationError
        CVODES failure (with the time, tolerances and a hint), blow-up of a state (with
        the time and the state), or divergence of a chaotic watermark.

    Warns
    -----
    UserWarning
        If x or xhat leaves the scenario's box.
    """
    return simulate_batch(scenario, [seed], batch_size=1)[0]


def simulate_batch(
    scenario: Scenario, seeds: Sequence[int], *, batch_size: int | None = None
) -> list[SimulationResult]:
    """Run many seeds, ``batch_size`` of them stacked into one CVODES state per call.

    Run ``i`` uses the same random inputs as ``simulate(scenario, seed=seeds[i])``.  The
    stacked runs share CVODES' step-size control (a weighted RMS norm over the whole
    batch), so a run's result agrees with its single run to the integration tolerance,
    not bit for bit; the same seeds and batch size give bit-identical results.

    Parameters
    ----------
    scenario : Scenario
        What to simulate.
    seeds : sequence of int
        One seed per run.
    batch_size : int, optional
        Runs per stacked call; default ``min(len(seeds), 64)``.

    Returns
    -------
    list of SimulationResult
        In the order of ``seeds``.
    """
    seeds = [_check_seed(s) for s in seeds]
    if not seeds:
        return []
    bs = min(len(seeds), 64) if batch_size is None else int(batch_size)
    if bs < 1:
        raise InvalidInputError(f"batch_size must be >= 1; got {batch_size}")
    # The generator alone, integrated once at tight tolerance (raises a clear error if it
    # diverges); the loop restarts theta from it at every step.
    theta = scenario.watermark.states(scenario.n_steps + 1, scenario.dt)
    results: list[SimulationResult] = []
    for i in range(0, len(seeds), bs):
        chunk = seeds[i : i + bs]
        # The last chunk is padded with its own first seed so that one compiled size serves.
        padded = chunk + [chunk[0]] * (bs - len(chunk))
        results.extend(_run_batch(scenario, padded, theta)[: len(chunk)])
    return results


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidInputError(f"seed must be a non-negative integer; got {seed!r}")
    return int(seed)


def _inputs(scenario: Scenario, seed: int, lay: Any, theta: FloatArray) -> FloatArray:
    """Per-step parameters q of one run, shape ``(n_q, N + 1)``."""
    plant = scenario.plant
    n, m, p = plant.n_states, plant.n_inputs, plant.n_outputs
    N1 = scenario.n_steps + 1
    noise_seq, wm_seq = np.random.SeedSequence(seed).spawn(2)
    omega, nu = scenario.noise.sample(n, p, N1, np.random.default_rng(noise_seq))
    xi = scenario.watermark.samples(m, N1, scenario.dt, np.random.default_rng(wm_seq))
    q = np.zeros((lay.n_q, N1))
    qs = lay.q_slices()
    q[qs["omega"]] = omega
    q[qs["nu"]] = nu
    q[qs["xi"]] = xi
    q[qs["theta"]] = theta
    attack = scenario.attack
    if isinstance(attack, ReplayAttack):
        S = steps_of(attack.start, scenario.dt, "attack start")
        t = np.arange(N1, dtype=np.float64) * scenario.dt
        q[qs["du"], S:] = attack.offsets(t[S:], m)
        q[qs["replace"], S:] = 1.0 if attack.replace_input else 0.0
        q[qs["replaying"], S:] = 1.0
    return q


def _run_batch(scenario: Scenario, seeds: list[int], theta: FloatArray) -> list[SimulationResult]:
    B = len(seeds)
    loop = scenario.compiled(B)
    lay = loop.layout
    N = scenario.n_steps
    qs, os_ = lay.q_slices(), lay.out_slices()
    Q = np.stack([_inputs(scenario, s, lay, theta) for s in seeds])  # (B, n_q, N + 1)
    s0 = np.concatenate([scenario.x0, scenario.xhat0])
    S0 = np.tile(s0, B)
    attack = scenario.attack
    S_start = steps_of(attack.start, scenario.dt, "attack start") if attack.start else N

    states = np.empty((B, lay.n_s, N + 1))
    outs = np.empty((B, 1 + lay.n_out, N + 1))
    states[:, :, 0] = s0
    # Phase 1: healthy operation (the whole run without attack).
    _integrate(loop, scenario, S0, Q, 0, S_start, states, outs)
    if S_start < N:
        # The attacker recorded y_sent on [0, start]; the sample at `start` is what the
        # sensor sends at that instant (computed from the state there).
        rec_last = _outputs(loop, states[:, :, S_start], Q[:, :, S_start])
        record = np.concatenate(
            [outs[:, 1 + os_["y_sent"].start : 1 + os_["y_sent"].stop, :S_start],
             rec_last[:, os_["y_sent"], None]],
            axis=2,
        )  # fmt: skip
        lag = steps_of(attack.effective_lag, scenario.dt, "replay lag")  # type: ignore[attr-defined]
        k = np.arange(S_start, N + 1)
        Q[:, qs["y_par"], S_start:] = record[:, :, k - lag]
        # Phase 2: replay, starting from the state reached at the attack start.
        S1 = states[:, :, S_start].reshape(-1)
        _integrate(loop, scenario, S1, Q, S_start, N, states, outs)
    last = _outputs(loop, states[:, :, N], Q[:, :, N])
    outs[:, 1:, N] = last
    outs[:, 0, N] = 0.0
    return [_assemble(scenario, seeds[j], states[j], outs[j], theta, lay) for j in range(B)]


def _outputs(loop: CompiledLoop, S: FloatArray, Q: FloatArray) -> FloatArray:
    """Sample-time outputs for B runs at one time, ``(B, n_out)``."""
    B = S.shape[0]
    out = loop.outputs(S.reshape(-1), Q.reshape(-1))
    return as_blocks(out, B).reshape(B, -1)


def _integrate(
    loop: CompiledLoop,
    scenario: Scenario,
    S_init: FloatArray,
    Q: FloatArray,
    k0: int,
    k1: int,
    states: FloatArray,
    outs: FloatArray,
) -> None:
    """Steps k0..k1-1 in one mapaccum call; fills ``states[:, :, k0+1:k1+1]``, ``outs``."""
    B = Q.shape[0]
    n_steps = k1 - k0
    Qs = as_stacked(Q[:, :, k0:k1])
    try:
        traj, out = loop.run(n_steps)(S_init, Qs)
    except RuntimeError as exc:
        _diagnose_failure(loop, scenario, S_init, Q, k0, k1, exc)
        raise  # _diagnose_failure always raises; keeps type checkers informed
    states[:, :, k0 + 1 : k1 + 1] = as_blocks(traj, B)
    outs[:, :, k0:k1] = as_blocks(out, B)
    _check_blowup(scenario, states[:, :, : k1 + 1], B)


def _state_label(scenario: Scenario, i: int) -> str:
    names = scenario.plant.state_names
    n = len(names)
    if i < n:
        return f"plant state {names[i]} (x[{i}])"
    return f"observer state {names[i - n]} (xhat[{i - n}])"


def _check_blowup(scenario: Scenario, states: FloatArray, B: int) -> None:
    bad = ~np.isfinite(states) | (np.abs(states) > BLOWUP_BOUND)
    if not bad.any():
        return
    run, i, k = np.argwhere(bad)[np.argmin(np.argwhere(bad)[:, 2])]
    value = states[run, i, k]
    raise SimulationError(
        f"{_state_label(scenario, int(i))} blew up at t = {k * scenario.dt:.4g} s "
        f"(value {value:.3g}) in run {run} of the batch: the closed loop is unstable for "
        "these gains/initial states, or the attack input drives the plant away; check the "
        "gains (Lemma 3), x0, xhat0 and the attack's input_offset"
    )


def _diagnose_failure(
    loop: CompiledLoop,
    scenario: Scenario,
    S_init: FloatArray,
    Q: FloatArray,
    k0: int,
    k1: int,
    exc: Exception,
) -> None:
    """Re-run step by step to find the failing step, then raise a SimulationError."""
    B = Q.shape[0]
    S = np.asarray(S_init, dtype=float)
    for k in range(k0, k1):
        try:
            S_next, _ = loop.step(S, Q[:, :, k].reshape(-1))
        except RuntimeError:
            blocks = S.reshape(B, -1)
            run, i = np.unravel_index(int(np.argmax(np.abs(blocks))), blocks.shape)
            raise SimulationError(
                f"CVODES failed on the step [{k * scenario.dt:.4g}, {(k + 1) * scenario.dt:.4g}] s "
                f"({loop.solver.describe()}); largest state there: "
                f"{_state_label(scenario, int(i))} = {blocks[run, i]:.4g} in run {run}. "
                "Hint: a state may be diverging (unstable loop or attack input); otherwise "
                "loosen rtol/atol, raise solver_options={'max_num_steps': ...}, or try "
                "method='bdf' for a stiff plant"
            ) from exc
        S = np.asarray(S_next, dtype=float).reshape(-1)
        _check_blowup(scenario, S.reshape(B, -1, 1), B)
    raise SimulationError(
        f"CVODES failed between t = {k0 * scenario.dt:g} s and {k1 * scenario.dt:g} s "
        f"({loop.solver.describe()}) but not when stepping alone: {exc}"
    ) from exc


def _assemble(
    scenario: Scenario, seed: int, s: FloatArray, out: FloatArray, theta: FloatArray, lay: Any
) -> SimulationResult:
    n = lay.n
    os_ = {k: slice(v.start + 1, v.stop + 1) for k, v in lay.out_slices().items()}
    t = np.arange(scenario.n_steps + 1, dtype=np.float64) * scenario.dt
    det = scenario.detector
    energy, g = det.monitor(out[0, :-1], scenario.dt)
    alarms = det.alarms(g)
    start = scenario.attack.start
    first = float(t[np.argmax(alarms)]) if alarms.any() else None
    if start is None:
        false_alarm, delay = bool(alarms.any()), None
    else:
        before = t < start - 1e-9
        false_alarm = bool(alarms[before].any())
        after = alarms & ~before
        delay = float(t[np.argmax(after)] - start) if after.any() else None
    x, xhat = s[:n], s[n : 2 * n]
    left, exit_time = _box_check(scenario, t, x, xhat)
    xi = out[os_["xi"]]
    return SimulationResult(
        t=t,
        x=x.copy(),
        xhat=xhat.copy(),
        theta=theta.copy(),
        y_sent=out[os_["y_sent"]].copy(),
        y_received=out[os_["y_rec"]].copy(),
        u=out[os_["u"]].copy(),
        u_plant=out[os_["u_plant"]].copy(),
        xi=xi.copy(),
        residual=out[os_["r"]].copy(),
        energy=energy,
        g=g,
        threshold=det.threshold,
        alarms=alarms,
        first_alarm=first,
        detection_delay=delay,
        false_alarm=false_alarm,
        attack_start=None if start is None else float(start),
        left_box=left,
        box_exit_time=exit_time,
        watermark_power=float(np.mean(np.sum(xi**2, axis=0))),
        seed=seed,
        settings=scenario.settings(),
    )


def _box_check(
    scenario: Scenario, t: FloatArray, x: FloatArray, xhat: FloatArray
) -> tuple[bool, float | None]:
    if scenario.box is None:
        return False, None
    lo, up = scenario.box
    outside = np.zeros(t.shape, dtype=bool)
    where = ""
    for label, z in (("x", x), ("xhat", xhat)):
        bad = (z < lo[:, None]) | (z > up[:, None])
        if bad.any() and not where:
            i, k = np.argwhere(bad)[np.argmin(np.argwhere(bad)[:, 1])]
            where = (
                f"{label}[{i}] ({scenario.plant.state_names[i]}) = {z[i, k]:.4g} outside "
                f"[{lo[i]:g}, {up[i]:g}] at t = {t[k]:.4g} s"
            )
        outside |= bad.any(axis=0)
    if not outside.any():
        return False, None
    warnings.warn(
        f"the trajectory left the certificate's state box: {where}; outside it the "
        "observer/controller certificates (and the theoretical threshold) say nothing",
        UserWarning,
        stacklevel=4,
    )
    return True, float(t[np.argmax(outside)])
