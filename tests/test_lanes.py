"""The fast path's lane kernel (simulation/_lanes.py) and the faster input draws.

Oracles: CasADi's virtual machine evaluating the same step Function (``mapaccum``), numpy's
own ``Generator.uniform``, the held watermark values written out with ``np.repeat`` over
the whole horizon, and ``e^t`` for where an unstable run crosses the blow-up bound.
"""

from __future__ import annotations

import ctypes
import math
import platform
import subprocess
import sys
from contextlib import nullcontext

import casadi as ca
import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi.signals import _compiled
from wmcasadi.signals.noise import UniformNoise
from wmcasadi.signals.watermarks import BernoulliWatermark
from wmcasadi.simulation import _cache, _lanes
from wmcasadi.simulation._lanes import lane_kernel, lane_source, libmvec_functions
from wmcasadi.simulation.simulate import summarise_batch

pytestmark = pytest.mark.skipif(_compiled.find_compiler() is None, reason="no C compiler")


def _step(extra_ops: bool = True) -> ca.Function:
    """A step ``(s, w, xi, att, theta) -> (s_next, out)`` with every operation the emitter
    prints: arithmetic, libm functions, comparisons, logic and ``if_else``."""
    s, w = ca.SX.sym("s", 3), ca.SX.sym("w", 2)
    xi, att, th = ca.SX.sym("xi", 1), ca.SX.sym("att", 2), ca.SX.sym("theta", 1)
    a = ca.sin(s[0]) * ca.cos(s[1]) + ca.tanh(s[2]) / (2 + s[0] ** 2)
    b = ca.exp(-(s[1] ** 2)) + ca.log(1 + s[2] ** 2) - ca.atan(s[0]) * ca.tan(0.1 * s[1])
    c = ca.sqrt(1 + ca.fabs(s[2])) + ca.power(1.5 + ca.sin(s[0]), s[1] / 4) + s[0] ** 3
    sel = ca.if_else(att[0] > 0.5, att[1], xi[0])  # replay-style selection
    logic = ca.logic_and(s[0] < s[1], ca.logic_not(s[2] >= 0)) + ca.logic_or(s[0] == 0, s[1] != 1)
    ds = ca.vertcat(-s[0] + a + w[0], -0.5 * s[1] + b * sel + w[1], -s[2] + 0.1 * c + th[0])
    out = ca.vertcat(sel, logic, 1.0 / (2 + s[0]), -s[1] + ca.fabs(s[2]) ** 2.5 + 2 * s[0])
    if not extra_ops:
        ds, out = ca.vertcat(-s[0] + w[0], -s[1] + sel, -s[2] + th[0]), ca.vertcat(sel)
    s_next = s + 0.01 * ds
    return ca.Function("step", [s, w, xi, att, th], [s_next, out])


def _inputs(B: int, L: int, rng: np.random.Generator) -> list[np.ndarray]:
    W = rng.uniform(-1, 1, (B, L, 2))
    XI = np.sign(rng.uniform(-1, 1, (B, L, 1)))
    ATT = np.zeros((B, L, 2))
    ATT[:, L // 2 :, 0] = 1.0
    ATT[:, :, 1] = rng.uniform(-1, 1, (B, L))
    TH = rng.uniform(-0.1, 0.1, (B, L, 1))
    return [W, XI, ATT, TH]


def _vm_equal(vector_math: bool):
    """Bit for bit without libmvec; within a few ulp with it (4 ulp per function, glibc)."""
    if not vector_math:
        return np.testing.assert_array_equal
    return lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)


_NO_LIBMVEC = "libmvec's AVX2 functions need x86-64 glibc (2.22 or later) and an AVX2 CPU"


@pytest.mark.parametrize("vector_math", [False, True])
@pytest.mark.parametrize("B", [1, 5, 8])  # 5: the last lane group is padded
def test_lane_kernel_equals_the_vm(B, vector_math):
    if vector_math and not libmvec_functions():
        pytest.skip(_NO_LIBMVEC)
    step = _step()
    kernel, note = lane_kernel(step, "lanes_test_kernel", vector_math=vector_math)
    assert kernel is not None, note
    assert kernel.vector_math == vector_math and ("libmvec" in note) == vector_math
    equal = _vm_equal(vector_math)
    L = 60
    rng = np.random.default_rng(4)
    S0 = rng.uniform(-0.5, 0.5, (B, 3))
    inputs = _inputs(B, L, rng)
    S = S0.copy()
    after, out = np.empty((B, L, 3)), np.empty((B, L, 4))
    assert kernel(S, inputs, False, after, out, np.arange(4, dtype=np.intc), 1e3)
    vm = step.mapaccum("acc", L)
    for b in range(B):
        s_next, o = vm(S0[b], *(a[b].T for a in inputs))
        equal(after[b], np.array(s_next).T)
        equal(out[b], np.array(o).T)
        np.testing.assert_array_equal(S[b], after[b, -1])
    # a shared anchor row (th_stride 0) is every run's, and selected rows are those rows
    shared = inputs[:3] + [np.ascontiguousarray(inputs[3][0])]
    S2, out2 = S0.copy(), np.empty((B, L, 2))
    assert kernel(S2, shared, True, None, out2, np.array([3, 0], dtype=np.intc), 1e3)
    for b in range(B):
        _, o = vm(S0[b], *(a[b].T for a in inputs[:3]), inputs[3][0].T)
        equal(out2[b], np.array(o).T[:, [3, 0]])


@pytest.mark.skipif(not libmvec_functions(), reason=_NO_LIBMVEC)
def test_libmvec_functions_are_within_4_ulp_of_libm():
    """glibc's stated bound for its vector functions (to the exact value), checked here
    against Python's math module (libm) on 24,000 arguments per function that this
    machine's libmvec has, the kernel's way: 4 lanes per call."""
    s, w = ca.SX.sym("s", 1), ca.SX.sym("w", 2)
    xi, att, th = ca.SX.sym("xi", 1), ca.SX.sym("att", 1), ca.SX.sym("theta", 1)
    x, pos = w[0], w[1]
    funcs = [(ca.sin, math.sin, x), (ca.cos, math.cos, x), (ca.tan, math.tan, x),
             (ca.atan, math.atan, x), (ca.tanh, math.tanh, x), (ca.exp, math.exp, x),
             (ca.log, math.log, pos)]  # fmt: skip
    funcs = [f for f in funcs if f"_ZGVdN4v_{f[1].__name__}" in libmvec_functions()]
    out = ca.vertcat(*(f(a) for f, _, a in funcs))
    step = ca.Function("step", [s, w, xi, att, th], [s, out])
    kernel, note = lane_kernel(step, "lanes_test_libmvec", vector_math=True)
    assert kernel is not None and kernel.vector_math, note
    assert all(f"{f[1].__name__}" in note for f in funcs), note
    rng = np.random.default_rng(7)
    B, L = 8, 3000
    W = np.stack([rng.uniform(-30, 30, (B, L)), np.exp(rng.uniform(-30, 30, (B, L)))], axis=2)
    inputs = [W, np.zeros((B, L, 1)), np.zeros((B, L, 1)), np.zeros((B, L, 1))]
    got = np.empty((B, L, len(funcs)))
    sel = np.arange(len(funcs), dtype=np.intc)
    assert kernel(np.zeros((B, 1)), inputs, False, None, got, sel, 1.0)
    args = {id(x): W[..., 0].ravel(), id(pos): W[..., 1].ravel()}
    for i, (_, ref, a) in enumerate(funcs):
        want = np.array([ref(v) for v in args[id(a)]])
        ulps = np.abs(got[..., i].ravel() - want) / np.spacing(np.abs(want))
        assert ulps.max() <= 4.0, (ref.__name__, ulps.max())


@pytest.mark.skipif(not libmvec_functions(), reason=_NO_LIBMVEC)
def test_a_vector_build_that_does_not_link_falls_back_to_libms_calls(monkeypatch, tmp_path):
    monkeypatch.setenv("WMCASADI_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(_lanes, "_LIBMVEC", ("-lno_such_vector_library",))
    kernel, note = lane_kernel(_step(), "lanes_test_fallback", vector_math=True)
    assert kernel is not None and not kernel.vector_math, note
    assert "libmvec's" not in note
    assert "the AVX2 build failed" in note and "no_such_vector_library" in note
    # the scalar build is the VM's bit for bit
    B, L = 4, 20
    rng = np.random.default_rng(3)
    S0, inputs = rng.uniform(-0.5, 0.5, (B, 3)), _inputs(B, L, rng)
    S, after, out = S0.copy(), np.empty((B, L, 3)), np.empty((B, L, 4))
    assert kernel(S, inputs, False, after, out, np.arange(4, dtype=np.intc), 1e3)
    s_next, _ = _step().mapaccum("acc", L)(S0[1], *(a[1].T for a in inputs))
    np.testing.assert_array_equal(after[1], np.array(s_next).T)


def test_libmvec_is_found_where_the_machine_has_it():
    """Independent of the library's own checks: the CPU flags by grep, the C library by
    the interpreter, libmvec and its cosine by ctypes."""
    grep = subprocess.run(["grep", "-qw", "avx2", "/proc/cpuinfo"], check=False)
    try:
        cos = hasattr(ctypes.CDLL("libmvec.so.1"), "_ZGVdN4v_cos")
    except OSError:
        cos = False
    expected = (sys.platform == "linux" and platform.machine() == "x86_64"
                and platform.libc_ver()[0] == "glibc" and grep.returncode == 0 and cos)  # fmt: skip
    assert ("_ZGVdN4v_cos" in libmvec_functions()) == expected
    if expected:  # a step with libm functions is built with it
        kernel, note = lane_kernel(_step(), "lanes_test_found")
        assert kernel is not None and kernel.vector_math and "libmvec's" in note, note


def test_lane_kernel_flags_a_run_that_leaves_the_bound():
    step = _step(extra_ops=False)
    kernel, note = lane_kernel(step, "lanes_test_bound")
    assert kernel is not None, note
    B, L = 6, 20
    inputs = _inputs(B, L, np.random.default_rng(1))
    S = np.zeros((B, 3))
    S[4, 0] = 50.0  # beyond the bound 10 from the first step on
    out = np.empty((B, L, 1))
    assert not kernel(S, inputs, False, None, out, np.zeros(1, dtype=np.intc), 10.0)
    S = np.zeros((B, 3))
    S[2, 1] = np.nan
    assert not kernel(S, inputs, False, None, out, np.zeros(1, dtype=np.intc), 10.0)
    assert kernel(np.zeros((B, 3)), inputs, False, None, out, np.zeros(1, dtype=np.intc), 10.0)


def test_an_operation_the_emitter_does_not_print_gives_none():
    s, w = ca.SX.sym("s", 1), ca.SX.sym("w", 1)
    xi, att, th = ca.SX.sym("xi", 1), ca.SX.sym("att", 1), ca.SX.sym("theta", 0)
    step = ca.Function("step", [s, w, xi, att, th], [s + ca.erf(s) * w, xi])
    assert lane_source(step, "k") is None
    kernel, note = lane_kernel(step)
    assert kernel is None and "does not print" in note


def test_uniform_noise_rows_are_numpys_uniform_bit_for_bit():
    noise = UniformNoise(w_max=[0.05, 0.1, 0.2, 0.3], v_max=0.07)
    scale = np.array([0.05, 0.1, 0.2, 0.3, 0.07])
    for seed in range(5):
        take = noise.rows_sampler(4, 1, 3000, np.random.default_rng(seed))
        got = np.concatenate([take(k) for k in (1, 999, 2000)])
        ref = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(3000, 5)) * scale
        np.testing.assert_array_equal(got, ref)
        omega, nu = noise.sample(4, 1, 3000, np.random.default_rng(seed))
        np.testing.assert_array_equal(np.vstack([omega, nu]).T, ref)


def test_bernoulli_rows_in_blocks_are_the_held_draws():
    wm = BernoulliWatermark(period=0.1)
    for seed, blocks in ((0, (1, 9, 10, 25, 955)), (1, (1000,)), (2, (3, 0, 7, 990))):
        take = wm.rows_sampler(2, 1000, 0.01, np.random.default_rng(seed))
        got = np.concatenate([take(k) for k in blocks])
        coins = np.random.default_rng(seed).integers(0, 2, size=(100, 2))
        ref = np.repeat((2.0 * coins - 1.0) / np.sqrt(2), 10, axis=0)
        np.testing.assert_array_equal(got, ref)


def test_a_blow_up_on_the_lane_kernel_is_located_as_on_the_vm(monkeypatch):
    # x' = x + u with K = 0: x(t) = e^t grows past the blow-up bound 1e8 at t = ln(1e8) s
    plant = wm.plants.linear_plant([[1.0]], [[1.0]], [[1.0]], [[0.1]], name="unstable")
    gains = wm.Gains(K=[[0.0]], L=[[0.0]], G=[[0.0]])
    sc = wm.Scenario(plant, gains, t_final=25.0, x0=[1.0], integrator="rk4",
                     attack=wm.NoAttack(), noise=wm.NoNoise())  # fmt: skip
    messages = []
    for backend in ("c", "vm"):
        if backend == "vm":
            monkeypatch.setattr(_cache, "_loops", type(_cache._loops)())
            monkeypatch.setattr(_compiled, "find_compiler", lambda: None)
        for call in (lambda: wm.simulate(sc, seed=0), lambda: summarise_batch(sc, [0, 1])):
            with pytest.raises(wm.SimulationError, match="blew up at t = ") as err:
                with pytest.warns(UserWarning) if backend == "vm" else nullcontext():
                    call()
            messages.append(str(err.value).split(" in run")[0])
    assert len(set(messages)) == 1, messages
    # RK4's growth per step is the Taylor sum of e^h: first sample above 1e8 near ln(1e8)
    t = float(messages[0].split("t = ")[1].split(" s")[0])
    assert abs(t - np.log(1e8)) <= 0.02
