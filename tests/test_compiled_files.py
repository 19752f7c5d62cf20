"""Compilation to C leaves no files behind, and without a compiler both loops run on CasADi's
virtual machine and say so.

Each case runs a short simulation in a fresh process from an empty working directory, with an
empty compile cache and an empty ``TMPDIR``, and lists what is there while the compiled
Functions are loaded (a process killed then, e.g. a Monte-Carlo worker, cleans up nothing)
and what is left after it exits.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

# The fast path of one run, and a CVODES batch whose right-hand side is compiled after its
# first call (the threshold lowered from 100,000 run-steps) and then run again on the C code.
SCRIPT = """
import dataclasses, json, os, tempfile, warnings
import wmcasadi as wm
from wmcasadi.paper.constants import paper_gains
from wmcasadi.paper.setups import robot_scenario
from wmcasadi.simulation import _loop

_loop.JIT_AFTER_RUN_STEPS = 200
sc = robot_scenario(paper_gains("paper-opt"), watermark="bernoulli", threshold=None,
                    t_final=5.0, attack_start=3.0)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    fast = wm.simulate(dataclasses.replace(sc, integrator="rk4"), seed=0)
first = wm.simulate_batch(sc, [0, 1], batch_size=2)
loop = sc.compiled(2)
second = wm.simulate_batch(sc, [0, 1], batch_size=2)
print(json.dumps({
    "rk4_backend": fast.settings["rk4_backend"], "rk4_note": fast.settings["rk4_note"],
    "rk4_vector_math": fast.settings["rk4_vector_math"],
    "cvodes_backend": loop.backend, "cvodes_note": loop.backend_note,
    "warnings": [str(w.message) for w in caught],
    "cwd_during": os.listdir("."), "tmp_during": os.listdir(tempfile.gettempdir()),
    "g_rk4": fast.g.tolist(), "g_first": first[0].g.tolist(), "g_second": second[0].g.tolist(),
}))
"""


def _run(tmp_path: Path, **env: str) -> tuple[dict, dict[str, list[str]]]:
    dirs = {name: tmp_path / name for name in ("cwd", "cache", "tmp")}
    for d in dirs.values():
        d.mkdir()
    full_env = {**os.environ, "WMCASADI_CACHE_DIR": str(dirs["cache"]), "TMPDIR": str(dirs["tmp"])}
    full_env.update(env)
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT],
        cwd=dirs["cwd"],
        env=full_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    left = {name: sorted(str(p.relative_to(d)) for p in d.rglob("*")) for name, d in dirs.items()}
    return json.loads(proc.stdout.splitlines()[-1]), left


@pytest.fixture(scope="module")
def with_compiler(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("with_compiler"))


def test_compiling_leaves_nothing_in_the_working_or_temporary_directory(with_compiler):
    out, left = with_compiler
    assert out["rk4_backend"] == "c", out["rk4_note"]
    assert out["cvodes_backend"] == "c", out["cvodes_note"]
    assert out["warnings"] == []
    assert out["cwd_during"] == [] and left["cwd"] == []
    assert out["tmp_during"] == [] and left["tmp"] == []
    # only the finished libraries stay, in the cache (no sources, objects or partial files)
    assert left["cache"] and all(p == "c" or p.endswith(".so") for p in left["cache"])
    # the run on the compiled right-hand side repeats the run on the VM bit for bit
    np.testing.assert_array_equal(out["g_second"], out["g_first"])


def test_without_a_compiler_both_loops_run_on_the_vm_and_say_so(tmp_path, with_compiler):
    out, left = _run(tmp_path, CC=str(tmp_path / "no-such-cc"))
    assert out["rk4_backend"] == "vm" and "no C compiler" in out["rk4_note"]
    assert "no-such-cc" in out["rk4_note"]
    assert any("virtual machine" in w and "no C compiler" in w for w in out["warnings"])
    assert out["cvodes_backend"] == "vm" and "no C compiler" in out["cvodes_note"]
    assert out["cwd_during"] == [] and out["tmp_during"] == []
    assert left == {"cwd": [], "cache": [], "tmp": []}
    # the VM does the same operations in the same order as the C code (libmvec's vector
    # functions, where the C code calls them, are within 4 ulp of libm's)
    ref, _ = with_compiler
    if ref["rk4_vector_math"]:
        np.testing.assert_allclose(out["g_rk4"], ref["g_rk4"], rtol=1e-12, atol=0.0)
    else:
        np.testing.assert_array_equal(out["g_rk4"], ref["g_rk4"])
    np.testing.assert_array_equal(out["g_first"], ref["g_first"])
    np.testing.assert_array_equal(out["g_second"], ref["g_second"])
