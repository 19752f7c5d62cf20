"""Hostile inputs across the public API and the command line (issue 7, the audit module).

Each API case asserts the wmcasadi exception class (a subclass of ValueError or RuntimeError)
and that the message names the offending argument, field or file together with what was
expected and what came. Each CLI case runs the installed ``wmcasadi`` console script in a
subprocess and asserts exit code 2, exactly one line on stderr naming the option or file, and
no Python traceback. The cases use a one-state plant, the robot's two-vertex polytope and a
design from ``initial_design`` (no co-design iterations), so the module stays fast.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np
import pytest

import wmcasadi as wm
from wmcasadi._io import digest
from wmcasadi.paper.constants import PAPER_OPT_GAINS

INF4 = np.full(4, np.inf)
X = ca.SX.sym("x")
X2 = ca.SX.sym("x", 2)


@dataclass(frozen=True)
class Case:
    """One hostile input: ``call(env)`` must raise ``exc`` with every word in its message."""

    id: str
    call: Callable[[SimpleNamespace], Any]
    exc: type[Exception]
    words: tuple[str, ...]


def _plant(f: Any, x: Any = X, **kw: Any) -> wm.Plant:
    n = x.shape[0]
    return wm.Plant(x, f, np.ones((n, 1)), np.ones((1, n)), [[1.0]], **kw)


def _scenario(env: SimpleNamespace, **kw: Any) -> wm.Scenario:
    kw.setdefault("detector", wm.ResidualEnergyDetector(window=0.2))
    gains = kw.pop("gains", env.tg)
    return wm.Scenario(env.tiny, gains, **{"t_final": 1.0, "dt": 0.01, **kw})


def _write(env: SimpleNamespace, name: str, text: str | bytes) -> Path:
    path = env.tmp / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def _edited_design(env: SimpleNamespace, name: str, edit: Callable[[dict], Any], *, rehash: bool):
    """The design file with ``edit`` applied to its record, the digest recomputed or not."""
    doc = json.loads(env.design_file.read_text())
    edit(doc["design"])
    doc["gains"] = doc["design"]["gains"]
    if rehash:
        doc["sha256"] = digest(doc["design"])
    return _write(env, name, json.dumps(doc))


@pytest.fixture(scope="module")
def env(tmp_path_factory) -> SimpleNamespace:
    tiny = wm.Plant(X, -X - 0.1 * ca.sin(X), [[1.0]], [[1.0]], [[0.5]], name="tiny")
    robot_poly = wm.JacobianPolytope.from_box(wm.plants.single_link_robot(), -INF4, INF4)
    assert len(robot_poly.vertices) == 2
    tmp = tmp_path_factory.mktemp("hostile")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        design = wm.initial_design(robot_poly, alpha=4.0, method="paper")
    assert design.success
    ns = SimpleNamespace(
        tiny=tiny,
        tiny_poly=wm.JacobianPolytope.from_box(tiny, -1.0, 1.0),
        robot_poly=robot_poly,
        tg=wm.Gains([[0.5]], [[0.5]], [[1.0]]),
        design=design,
        design_file=design.save(tmp / "design.json"),
        tmp=tmp,
    )
    ns.scenario = _scenario(ns)
    return ns


E, D, NS, UB = wm.InvalidInputError, wm.DimensionError, wm.NonSmoothError, wm.UnboundedJacobianError
FF, INF, SIM, CERT = (
    wm.FileFormatError,
    wm.InfeasibleDesignError,
    wm.SimulationError,
    wm.CertificateError,
)
NAN = float("nan")

# ------------------------------------------------------------------------------ model
MODEL = [
    Case(
        "plant-parameter-string",
        lambda e: _plant(-X * ca.SX.sym("k"), parameters={"k": "a"}),
        E,
        ("parameters['k'] must be a real number", "'a'"),
    ),
    Case(
        "catalogue-robot-string-parameter",
        lambda e: wm.plants.single_link_robot(m="heavy"),
        E,
        ("parameters['m'] must be a real number", "'heavy'"),
    ),
    Case(
        "box-refine-string",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, -1, 1, refine="no"),
        E,
        ("refine must be True or False", "'no'"),
    ),
    Case(
        "box-both-infinite",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, np.inf, np.inf),
        E,
        ("lower[0] = inf", "lower < +inf"),
    ),
    Case("plant-f-nan", lambda e: _plant(-X + NAN), E, ("f(0) is not finite", "nan")),
    Case("plant-B-nan", lambda e: wm.Plant(X, -X, [[NAN]], [[1]], [[1]]), E, ("B must be finite",)),
    Case(
        "plant-D-inf", lambda e: wm.Plant(X, -X, [[1]], [[1]], [[np.inf]]), E, ("D must be finite",)
    ),
    Case(
        "plant-C-shape",
        lambda e: wm.Plant(X2, -X2, [[1], [0]], [[1]], [[1]]),
        D,
        ("dimensions of C", "expected (any, 2)", "got (1, 1)"),
    ),
    Case(
        "plant-f-length",
        lambda e: wm.Plant(X2, -X2[0], [[1], [0]], [[1, 0]], [[1]]),
        D,
        ("dimensions of f", "expected (2, 1)", "got (1, 1)"),
    ),
    Case(
        "plant-x-numeric",
        lambda e: wm.Plant(np.zeros(1), -X, [[1]], [[1]], [[1]]),
        E,
        ("x must be a column casadi.SX", "got ndarray"),
    ),
    Case(
        "plant-f-string",
        lambda e: wm.Plant(X, "-x", [[1]], [[1]], [[1]]),
        E,
        ("f must be a casadi.SX", "'-x'"),
    ),
    Case("plant-fabs", lambda e: _plant(-X * ca.fabs(X)), NS, ("fabs", "refuses", "sqrt")),
    Case("plant-floor", lambda e: _plant(-ca.floor(X)), NS, ("operation floor",)),
    Case("plant-if-else", lambda e: _plant(ca.if_else(X > 0, -X, -2 * X)), NS, ("if_else",)),
    Case("plant-fmax", lambda e: _plant(-ca.fmax(X, 0)), NS, ("operation fmax",)),
    Case(
        "plant-free-symbol",
        lambda e: _plant(-X * ca.SX.sym("k")),
        E,
        ("symbols ['k']", "parameters={name: value}"),
    ),
    Case(
        "plant-state-names",
        lambda e: _plant(-X, state_names=["a", "b"]),
        D,
        ("state_names", "expected 1 names, got 2"),
    ),
    Case("jacobian-at-nan", lambda e: e.tiny.jacobian([NAN]), E, ("x must be finite", "nan")),
    Case(
        "box-lower-above-upper",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, 1.0, -1.0),
        E,
        ("lower[0] = 1.0", "upper[0] = -1.0", "need lower <= upper"),
    ),
    Case("box-nan", lambda e: wm.JacobianPolytope.from_box(e.tiny, NAN, 1), E, ("lower", "NaN")),
    Case(
        "box-length",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, [-1, -1], [1, 1]),
        D,
        ("dimensions of lower", "length 1", "length 2"),
    ),
    Case(
        "jacobian-unbounded-on-box",
        lambda e: wm.JacobianPolytope.from_box(_plant(-(X**3)), -np.inf, np.inf),
        UB,
        ("A_x[0, 0]", "[-inf, inf]", "finite bounds"),
    ),
    Case(
        "jacobian-leaves-sqrt-domain",
        lambda e: wm.JacobianPolytope.from_box(_plant(-ca.sqrt(X)), 0.0, 1.0),
        UB,
        ("sqrt", "[0.5, inf]", "finite bounds"),
    ),
    Case(
        "box-of-none",
        lambda e: wm.JacobianPolytope.from_box(None, -1, 1),
        E,
        ("plant must be a wmcasadi.Plant", "NoneType"),
    ),
    Case(
        "box-seed-float",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, -1, 1, seed=1.5),
        E,
        ("seed must be an integer >= 0", "1.5"),
    ),
    Case(
        "box-max-vertices-0",
        lambda e: wm.JacobianPolytope.from_box(e.tiny, -1, 1, max_vertices=0),
        E,
        ("max_vertices must be an integer >= 1", "0"),
    ),
    Case(
        "catalogue-robot-nan-parameter",
        lambda e: wm.plants.single_link_robot(g=NAN),
        E,
        ("parameters['g'] must be finite", "nan"),
    ),
    Case(
        "linear-plant-A-shape",
        lambda e: wm.plants.linear_plant([[1, 2]], [[1]], [[1]], [[1]]),
        D,
        ("dimensions of f", "got (1, 2)"),
    ),
]

# ---------------------------------------------------------------------------- certify
CERTIFY = [
    Case(
        "reachable-gains-none",
        lambda e: wm.reachable_threshold(
            e.robot_poly, None, wm.UniformNoise(0.1, 0.05), dt=0.01, watermark_peak=1.0
        ),
        E,
        ("gains must be a wmcasadi.Gains", "NoneType"),
    ),
    Case(
        "reachable-options-dict",
        lambda e: wm.reachable_threshold(
            e.robot_poly,
            PAPER_OPT_GAINS,
            wm.UniformNoise(0.1, 0.05),
            dt=0.01,
            watermark_peak=1.0,
            options={"n_samples": 10},
        ),
        E,
        ("options must be a wmcasadi.ReachOptions", "got dict"),
    ),
    Case(
        "reachable-noise-string",
        lambda e: wm.reachable_threshold(
            e.robot_poly, PAPER_OPT_GAINS, "loud", dt=0.01, watermark_peak=1.0
        ),
        E,
        ("noise must be UniformNoise", "'loud'"),
    ),
    Case(
        "upper-B-shape",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, B=[[1, 2]]),
        D,
        ("dimensions of D", "expected (1, 2)"),
    ),
    Case(
        "upper-C-nan",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, C=[[NAN]]),
        E,
        ("C must be finite",),
    ),
    Case(
        "upper-margin-negative",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, margin=-1),
        E,
        ("margin must be finite and > 0", "-1"),
    ),
    Case(
        "upper-unknown-solver-option",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, solver_options={"frobnicate": 1}),
        E,
        ("solver_options", "CLARABEL", "frobnicate"),
    ),
    Case(
        "upper-negative-max-iter",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, solver_options={"max_iter": -3}),
        E,
        ("solver_options", "max_iter", "-3"),
    ),
    Case(
        "upper-unknown-solver",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, solver="NOPE", raise_on_failure=True),
        E,
        ("solver 'NOPE' is not an installed cvxpy solver", "installed: CLARABEL"),
    ),
    Case(
        "upper-seed-bool",
        lambda e: wm.upper_incremental_gain(e.tiny_poly, seed=True),
        E,
        ("seed must be an integer >= 0", "True"),
    ),
    Case(
        "lower-n-samples-negative",
        lambda e: wm.lower_incremental_gain(e.tiny_poly, n_samples=-1),
        E,
        ("n_samples must be an integer >= 1", "-1"),
    ),
    Case(
        "lower-of-a-plant",
        lambda e: wm.lower_incremental_gain(e.tiny),
        E,
        ("poly must be a wmcasadi.JacobianPolytope", "from_box", "got Plant"),
    ),
    Case(
        "threshold-unknown-method",
        lambda e: wm.detector_threshold(e.robot_poly, PAPER_OPT_GAINS, (0.1, 0.05), method="x"),
        E,
        ("method must be one of", "'theorem1'", "got 'x'"),
    ),
    Case(
        "threshold-noise-nan",
        lambda e: wm.detector_threshold(e.robot_poly, PAPER_OPT_GAINS, (NAN, 0.05)),
        E,
        ("w_bar must be finite and >= 0", "nan"),
    ),
    Case(
        "threshold-dt-negative",
        lambda e: wm.detector_threshold(
            e.robot_poly, PAPER_OPT_GAINS, wm.UniformNoise(0.1, 0.05), dt=-0.01
        ),
        E,
        ("dt must be finite and > 0", "-0.01"),
    ),
    Case(
        "threshold-gains-of-another-plant",
        lambda e: wm.detector_threshold(e.robot_poly, e.tg, (0.1, 0.05)),
        D,
        ("dimensions of L", "expected (4, 1)", "got (1, 1)"),
    ),
    Case(
        "reachable-dt-zero",
        lambda e: wm.reachable_threshold(
            e.robot_poly, PAPER_OPT_GAINS, (0.1, 0.05), dt=0.0, watermark_peak=1.0
        ),
        E,
        ("dt must be finite and > 0", "0.0"),
    ),
    Case(
        "reachable-peak-negative",
        lambda e: wm.reachable_threshold(
            e.robot_poly, PAPER_OPT_GAINS, (0.1, 0.05), dt=0.01, watermark_peak=-1.0
        ),
        E,
        ("watermark_peak must be finite and >= 0", "-1.0"),
    ),
    Case(
        "reachable-x0-length",
        lambda e: wm.reachable_threshold(
            e.robot_poly, PAPER_OPT_GAINS, (0.1, 0.05), dt=0.01, watermark_peak=1.0, x0=[1, 2]
        ),
        D,
        ("dimensions of x0", "length 4", "length 2"),
    ),
]

# ----------------------------------------------------------------------------- design
DESIGN = [
    Case(
        "codesign-unknown-method",
        lambda e: wm.codesign(e.robot_poly, alpha=4.0, method="magic", progress=False),
        E,
        ("method must be one of ('paper', 'practical')", "'magic'"),
    ),
    Case(
        "codesign-unknown-output",
        lambda e: wm.codesign(e.robot_poly, alpha=4.0, output="magic", progress=False),
        E,
        ("output must be one of ('paper', 'physical')", "'magic'"),
    ),
    Case(
        "codesign-dt-negative",
        lambda e: wm.codesign(e.robot_poly, alpha=4.0, dt=-0.01, progress=False),
        E,
        ("dt must be finite and > 0", "-0.01"),
    ),
    Case(
        "codesign-G-init-shape",
        lambda e: wm.codesign(e.robot_poly, alpha=4.0, G_init=[[1, 2]], progress=False),
        D,
        ("dimensions of G_init", "expected (1, 1)", "got (1, 2)"),
    ),
    Case(
        "codesign-infeasible-with-hint",
        lambda e: wm.codesign(e.robot_poly, alpha=1e-6, iterations=1, progress=False),
        INF,
        ("certifies no positive beta", "beta0 = 0.01", "suggested settings"),
    ),
    Case(
        "initial-omega-max-negative",
        lambda e: wm.initial_design(e.robot_poly, alpha=4.0, omega_max=-1),
        E,
        ("omega_max must be finite and > 0", "-1"),
    ),
    Case(
        "initial-seed-float",
        lambda e: wm.initial_design(e.robot_poly, alpha=4.0, seed=0.5),
        E,
        ("seed must be an integer >= 0", "0.5"),
    ),
    Case("gains-K-nan", lambda e: wm.Gains([[NAN]], [[1]], [[1]]), E, ("K must be finite",)),
    Case(
        "gains-L-shape",
        lambda e: wm.Gains([[1, 2]], [[1]], [[1]]),
        D,
        ("dimensions of L", "expected (2, any)", "got (1, 1)"),
    ),
    Case(
        "gains-K-string",
        lambda e: wm.Gains("abc", [[1]], [[1]]),
        E,
        ("K must be a real matrix", "'abc'"),
    ),
    Case(
        "gains-K-3d",
        lambda e: wm.Gains(np.ones((1, 1, 1)), [[1]], [[1]]),
        D,
        ("K must be a 2-D matrix", "(1, 1, 1)"),
    ),
    Case(
        "reverify-on-a-plant",
        lambda e: e.design.reverify(e.robot_poly.plant),
        E,
        ("poly must be a wmcasadi.JacobianPolytope", "got Plant"),
    ),
    Case(
        "reverify-margin-negative",
        lambda e: e.design.reverify(e.robot_poly, margin=-1.0),
        E,
        ("margin must be finite and > 0", "-1.0"),
    ),
    Case(
        "reverify-on-another-polytope",
        lambda e: e.design.reverify(e.tiny_poly),
        FF,
        ("another plant or polytope", "'single_link_robot'"),
    ),
]

# ------------------------------------------------------------------------------ files
FILES = [
    Case(
        "simulation-save-into-missing-dir",
        lambda e: wm.simulate(e.scenario).save(e.tmp / "no" / "r.npz"),
        E,
        ("cannot write", "r.npz", "does not exist"),
    ),
    Case(
        "design-save-into-missing-dir",
        lambda e: e.design.save(e.tmp / "no" / "d.json"),
        E,
        ("cannot write", "no/d.json", "does not exist"),
    ),
    Case(
        "gains-save-onto-a-directory",
        lambda e: PAPER_OPT_GAINS.save(e.tmp),
        E,
        ("cannot write", "is a directory"),
    ),
    Case(
        "simulation-load-foreign-npz",
        lambda e: wm.SimulationResult.load(_foreign_npz(e)),
        FF,
        ("foreign.npz", "is not a wmcasadi simulation result", "no 'meta' entry"),
    ),
    Case(
        "montecarlo-store-not-sqlite",
        lambda e: wm.monte_carlo(
            e.scenario, 2, seed=0, progress=False, store=str(_write(e, "g.db", "garbage"))
        ),
        FF,
        ("g.db", "is not a usable SQLite store"),
    ),
    Case(
        "gains-load-missing",
        lambda e: wm.Gains.load(e.tmp / "missing.json"),
        FF,
        ("cannot read gains", "missing.json", "No such file"),
    ),
    Case(
        "gains-load-not-json",
        lambda e: wm.Gains.load(_write(e, "a.json", "{not json")),
        FF,
        ("cannot read gains", "a.json", "double quotes"),
    ),
    Case(
        "gains-load-missing-G",
        lambda e: wm.Gains.load(_write(e, "b.json", '{"K": [[1]], "L": [[1]]}')),
        FF,
        ("b.json", "needs the keys 'K', 'L' and 'G'"),
    ),
    Case(
        "gains-load-NaN",
        lambda e: wm.Gains.load(_write(e, "c.json", '{"K": [[NaN]], "L": [[1]], "G": [[1]]}')),
        FF,
        ("c.json", "field K[0][0] = NaN", "not a finite number"),
    ),
    Case(
        "gains-load-1e400",
        lambda e: wm.Gains.load(_write(e, "d.json", '{"K": [[1e400]], "L": [[1]], "G": [[1]]}')),
        FF,
        ("d.json", "field K[0][0] = 1e400", "overflows"),
    ),
    Case(
        "gains-load-ragged",
        lambda e: wm.Gains.load(
            _write(e, "f.json", '{"K": [[1, 2], [3]], "L": [[1]], "G": [[1]]}')
        ),
        FF,
        ("f.json", "gains.K must be a real matrix"),
    ),
    Case(
        "gains-load-binary",
        lambda e: wm.Gains.load(_write(e, "g.json", b"\x00\xff\xfe")),
        FF,
        ("cannot read gains", "g.json", "utf-8"),
    ),
    Case(
        "gains-load-checksum",
        lambda e: wm.Gains.load(_edited_design(e, "h.json", _double_G, rehash=False)),
        FF,
        ("h.json", "checksum mismatch"),
    ),
    Case(
        "design-load-checksum",
        lambda e: wm.DesignResult.load(
            _edited_design(e, "i.json", lambda d: d.update(beta=d["beta"] * 10), rehash=False)
        ),
        FF,
        ("i.json", "checksum mismatch", "modified or damaged"),
    ),
    Case(
        "design-load-a-gains-file",
        lambda e: wm.DesignResult.load(PAPER_OPT_GAINS.save(e.tmp / "gains.json")),
        FF,
        ("gains.json", "is not a wmcasadi design file"),
    ),
    Case(
        "design-load-field-missing",
        lambda e: wm.DesignResult.load(_edited_design(e, "j.json", _drop_beta, rehash=True)),
        FF,
        ("j.json", "field design.beta is missing"),
    ),
    Case(
        "design-load-matrix-string",
        lambda e: wm.DesignResult.load(
            _edited_design(e, "k.json", lambda d: d["matrices"].update(P_s="abc"), rehash=True)
        ),
        FF,
        ("k.json", "field design.matrices.P_s must be a matrix", "'abc'"),
    ),
    Case(
        "reverify-matrix-shape",
        lambda e: wm.DesignResult.load(
            _edited_design(e, "l.json", lambda d: d["matrices"].update(P_s=[[1.0]]), rehash=True)
        ).reverify(e.robot_poly),
        FF,
        ("matrices.P_s", "expected (4, 4)", "got (1, 1)"),
    ),
    Case(
        "simulation-load-json",
        lambda e: wm.SimulationResult.load(_write(e, "m.json", "{}")),
        FF,
        ("m.json", "is not a wmcasadi simulation result", "JSON text"),
    ),
    Case(
        "simulation-load-truncated-npz",
        lambda e: wm.SimulationResult.load(_write(e, "n.npz", b"PK\x03\x04abc")),
        FF,
        ("n.npz", "truncated or corrupt"),
    ),
]


def _foreign_npz(env: SimpleNamespace) -> Path:
    path = env.tmp / "foreign.npz"
    np.savez(path, a=np.zeros(3))
    return path


def _double_G(d: dict) -> None:
    d["gains"]["G"] = [[2.0 * d["gains"]["G"][0][0]]]


def _drop_beta(d: dict) -> None:
    del d["beta"]


# ------------------------------------------------------------------- signals, scenario
SIGNALS = [
    Case(
        "chaotic-phi-string",
        lambda e: wm.ChaoticWatermark([[-1]], "sin", [[1]], [0.1]),
        E,
        ("phi must be a callable", "got str"),
    ),
    Case(
        "chaotic-too-many-inputs",
        lambda e: _scenario(
            e,
            watermark=wm.ChaoticWatermark(-np.eye(2), lambda t: ca.sin(t), np.eye(2), [0.1, 0.1]),
        ),
        D,
        ("dimensions of Lambda", "expected (1, 2)", "1 inputs", "got (2, 2)"),
    ),
    Case(
        "replay-replace-input-string",
        lambda e: wm.ReplayAttack(start=0.5, replace_input="no"),
        E,
        ("replace_input must be True or False", "'no'"),
    ),
    Case(
        "noise-bound-string",
        lambda e: wm.UniformNoise(w_max="loud"),
        E,
        ("w_max must be a real vector", "'loud'"),
    ),
    Case(
        "scenario-box-one-bound",
        lambda e: _scenario(e, box=([-1.0],)),
        E,
        ("box must be a pair (lower, upper)", "length 1"),
    ),
    Case(
        "scenario-box-string",
        lambda e: _scenario(e, box="unit"),
        E,
        ("box must be a pair (lower, upper)", "got str"),
    ),
    Case("scenario-dt-zero", lambda e: _scenario(e, dt=0.0), E, ("dt must be finite and > 0",)),
    Case(
        "scenario-t-final-negative",
        lambda e: _scenario(e, t_final=-1.0),
        E,
        ("t_final must be finite and > 0", "-1.0"),
    ),
    Case(
        "scenario-t-final-nan",
        lambda e: _scenario(e, t_final=NAN),
        E,
        ("t_final must be finite and > 0", "nan"),
    ),
    Case(
        "scenario-t-final-off-grid",
        lambda e: _scenario(e, t_final=1.005),
        E,
        ("t_final = 1.005", "integer multiple of dt = 0.01"),
    ),
    Case(
        "scenario-gains-of-the-robot",
        lambda e: _scenario(e, gains=PAPER_OPT_GAINS),
        D,
        ("dimensions of K", "expected (1, 1)", "got (1, 4)"),
    ),
    Case(
        "scenario-gains-none",
        lambda e: wm.Scenario(e.tiny, None),
        E,
        ("gains must be a wmcasadi.Gains", "NoneType"),
    ),
    Case(
        "scenario-x0-length",
        lambda e: _scenario(e, x0=[1, 2]),
        D,
        ("dimensions of x0", "length 1", "length 2"),
    ),
    Case(
        "scenario-xhat0-inf", lambda e: _scenario(e, xhat0=[np.inf]), E, ("xhat0 must be finite",)
    ),
    Case(
        "scenario-unknown-method",
        lambda e: _scenario(e, method="rk99"),
        E,
        ("method must be one of ('adams', 'bdf')", "'rk99'"),
    ),
    Case(
        "scenario-watermark-string",
        lambda e: _scenario(e, watermark="gaussian"),
        E,
        ("watermark must be a wmcasadi.Watermark", "GaussianWatermark()", "got str"),
    ),
    Case(
        "scenario-detector-none",
        lambda e: _scenario(e, detector=None),
        E,
        ("detector must be a wmcasadi.ResidualEnergyDetector", "got NoneType"),
    ),
    Case(
        "scenario-noise-tuple",
        lambda e: _scenario(e, noise=(0.1, 0.1)),
        E,
        ("noise must be a wmcasadi.Noise", "UniformNoise", "got tuple"),
    ),
    Case(
        "scenario-unknown-cvodes-option",
        lambda e: _scenario(e, solver_options={"frob": 1}),
        E,
        ("solver_options {'frob': 1}", "refused by CVODES", "Unknown option: frob"),
    ),
    Case(
        "scenario-cvodes-option-type",
        lambda e: _scenario(e, solver_options={"abstol": "tiny"}),
        E,
        ("solver_options", "Illegal type for abstol"),
    ),
    Case(
        "scenario-max-num-steps-float",
        lambda e: _scenario(e, solver_options={"max_num_steps": 1.5}),
        E,
        ("solver_options['max_num_steps'] must be an integer >= 1", "1.5"),
    ),
    Case(
        "scenario-horizon-too-large-for-memory",
        lambda e: wm.simulate(_scenario(e, t_final=1e7)),
        E,
        ("t_final = 1e+07", "dt = 0.01", "GiB", "memory available"),
    ),
    Case(
        "gaussian-period-negative",
        lambda e: wm.GaussianWatermark(period=-0.1),
        E,
        ("period must be finite and > 0", "-0.1"),
    ),
    Case(
        "bernoulli-period-off-grid",
        lambda e: _scenario(e, watermark=wm.BernoulliWatermark(period=0.015)),
        E,
        ("period=0.015", "integer multiple of dt=0.01"),
    ),
    Case(
        "noise-bound-negative",
        lambda e: wm.UniformNoise(w_max=-0.1),
        E,
        ("w_max must be finite and >= 0", "-0.1"),
    ),
    Case(
        "noise-bound-length",
        lambda e: wm.simulate(_scenario(e, noise=wm.UniformNoise(w_max=[0.1, 0.1]))),
        D,
        ("dimensions of w_max", "length 1", "length 2"),
    ),
    Case(
        "noise-sequence-short",
        lambda e: wm.simulate(
            _scenario(e, noise=wm.NoiseSequence(np.zeros((5, 1)), np.zeros((5, 1))))
        ),
        D,
        ("dimensions of omega", ">= 101", "(5, 1)"),
    ),
    Case(
        "replay-start-negative",
        lambda e: wm.ReplayAttack(start=-1.0),
        E,
        ("start must be finite and > 0", "-1.0"),
    ),
    Case(
        "replay-lag-before-recording",
        lambda e: _scenario(e, attack=wm.ReplayAttack(start=0.5, lag=1.0)),
        E,
        ("lag = 1.0 s exceeds the attack start = 0.5 s",),
    ),
    Case(
        "replay-after-the-horizon",
        lambda e: _scenario(e, attack=wm.ReplayAttack(start=5.0)),
        E,
        ("attack start = 5.0 s", "t_final = 1.0 s"),
    ),
    Case(
        "replay-offset-nan",
        lambda e: _scenario(e, attack=wm.ReplayAttack(start=0.5, input_offset=NAN)),
        E,
        ("input_offset must be finite",),
    ),
    Case(
        "detector-window-zero",
        lambda e: wm.ResidualEnergyDetector(window=0.0),
        E,
        ("window must be finite and > 0", "0.0"),
    ),
    Case(
        "detector-threshold-nan",
        lambda e: wm.ResidualEnergyDetector(threshold=NAN),
        E,
        ("threshold must be finite and > 0", "nan"),
    ),
    Case(
        "detector-window-beyond-horizon",
        lambda e: _scenario(e, detector=wm.ResidualEnergyDetector(window=5.0)),
        E,
        ("window = 5.0 s", "t_final = 1.0 s"),
    ),
    Case(
        "chaotic-A-not-square",
        lambda e: wm.ChaoticWatermark([[1, 2]], lambda t: t, [[1]], [0.1]),
        D,
        ("dimensions of A", "square", "(1, 2)"),
    ),
]

# ------------------------------------------------------------------ simulation, experiments
RUNS = [
    Case(
        "montecarlo-threshold-string",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, threshold="high"),
        E,
        ("threshold must be a real number", "'high'"),
    ),
    Case(
        "montecarlo-windows-string",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, windows="all"),
        E,
        ("windows must be a wmcasadi.DetectionWindows", "got str"),
    ),
    Case(
        "montecarlo-of-none",
        lambda e: wm.monte_carlo(None, 2, seed=0, progress=False),
        E,
        ("scenario must be a wmcasadi.Scenario", "NoneType"),
    ),
    Case(
        "calibrate-of-none",
        lambda e: wm.calibrate_threshold(None, 100, seed=0),
        E,
        ("scenario must be a wmcasadi.Scenario", "NoneType"),
    ),
    Case(
        "empirical-threshold-of-a-string",
        lambda e: wm.empirical_threshold("runs", 0.1),
        E,
        ("runs must be a list of SimulationResult or an array", "got str"),
    ),
    Case(
        "batch-seed-float",
        lambda e: wm.simulate_batch(e.scenario, [0, 1.5]),
        E,
        ("seed must be an integer >= 0", "1.5"),
    ),
    Case(
        "simulate-none",
        lambda e: wm.simulate(None),
        E,
        ("scenario must be a wmcasadi.Scenario", "NoneType"),
    ),
    Case(
        "simulate-seed-float",
        lambda e: wm.simulate(e.scenario, seed=1.5),
        E,
        ("seed must be an integer >= 0", "1.5"),
    ),
    Case(
        "simulate-seed-negative",
        lambda e: wm.simulate(e.scenario, seed=-1),
        E,
        ("seed must be an integer >= 0", "-1"),
    ),
    Case(
        "simulate-seed-bool",
        lambda e: wm.simulate(e.scenario, seed=True),
        E,
        ("seed must be an integer >= 0", "True"),
    ),
    Case(
        "simulate-finite-escape",
        lambda e: wm.simulate(
            wm.Scenario(
                _plant(X**2),
                e.tg,
                t_final=5.0,
                x0=[2.0],
                detector=wm.ResidualEnergyDetector(window=0.2),
            )
        ),
        SIM,
        ("state x1", "blew up at t = 0.57", "escapes to infinity in finite time"),
    ),
    Case(
        "batch-seeds-string",
        lambda e: wm.simulate_batch(e.scenario, "abc"),
        E,
        ("seeds must be a sequence of int", "got str"),
    ),
    Case(
        "batch-seed-negative",
        lambda e: wm.simulate_batch(e.scenario, [0, -1]),
        E,
        ("seed must be an integer >= 0", "-1"),
    ),
    Case(
        "batch-size-zero",
        lambda e: wm.simulate_batch(e.scenario, [0, 1], batch_size=0),
        E,
        ("batch_size must be an integer >= 1", "0"),
    ),
    Case(
        "montecarlo-runs-float",
        lambda e: wm.monte_carlo(e.scenario, 2.5, seed=0, progress=False),
        E,
        ("runs must be an integer >= 1", "2.5"),
    ),
    Case(
        "montecarlo-seed-float",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0.5, progress=False),
        E,
        ("seed must be an integer >= 0", "0.5"),
    ),
    Case(
        "montecarlo-level-above-1",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, level=1.5),
        E,
        ("level must be in (0, 1)", "1.5"),
    ),
    Case(
        "montecarlo-unknown-executor",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, executor="threads"),
        E,
        ("executor must be one of ('process', 'serial', 'dask')", "'threads'"),
    ),
    Case(
        "montecarlo-keep-trace-beyond-runs",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, keep_traces=[5]),
        E,
        ("keep_traces must hold run indices in [0, 2)", "got 5"),
    ),
    Case(
        "montecarlo-workers-zero",
        lambda e: wm.monte_carlo(e.scenario, 2, seed=0, progress=False, workers=0),
        E,
        ("workers must be an integer >= 1", "0"),
    ),
    Case(
        "calibrate-false-alarm-zero",
        lambda e: wm.calibrate_threshold(e.scenario, 10, false_alarm=0.0, seed=0),
        E,
        ("false_alarm_probability must be in (0, 1)", "0.0"),
    ),
    Case(
        "calibrate-too-few-runs",
        lambda e: wm.calibrate_threshold(e.scenario, 2, false_alarm=0.01, seed=0),
        E,
        ("false_alarm_probability = 0.01 needs at least 99 runs", "got 2"),
    ),
    Case(
        "calibrate-seed-none",
        lambda e: wm.calibrate_threshold(e.scenario, 10, seed=None),
        E,
        ("seed must be an integer >= 0", "None"),
    ),
]

API_CASES = MODEL + CERTIFY + DESIGN + FILES + SIGNALS + RUNS


@pytest.mark.parametrize("case", API_CASES, ids=[c.id for c in API_CASES])
def test_hostile_api_input_gets_a_clear_error(env, case):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # degenerate-design notes are not errors
        with pytest.raises(case.exc) as info:
            case.call(env)
    err = info.value
    assert isinstance(err, wm.WmcasadiError) and isinstance(err, ValueError | RuntimeError)
    assert type(err).__module__.startswith("wmcasadi"), type(err)
    msg = str(err)
    for word in case.words:
        assert word in msg, (word, msg)
    assert "Traceback" not in msg and len(msg) < 2000


def test_the_audit_covers_at_least_60_api_inputs():
    ids = [c.id for c in API_CASES]
    assert len(ids) == len(set(ids)) and len(ids) >= 60


# ------------------------------------------------------------------------ command line
def _cli(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    script = shutil.which("wmcasadi", path=str(Path(sys.executable).parent))
    cmd = [script] if script else [sys.executable, "-c", _MAIN]
    env = {k: v for k, v in os.environ.items() if k != "WMCASADI_TRACEBACK"}
    return subprocess.run(
        [*cmd, *argv], cwd=cwd, capture_output=True, text=True, env=env, timeout=120
    )


_MAIN = "import sys; from wmcasadi.cli.main import main; sys.exit(main(sys.argv[1:]))"


def _cli_files(env: SimpleNamespace) -> dict[str, Path]:
    """The files the CLI cases point at (written once, into the module's directory)."""
    out = {
        "nan_gains": _write(
            env, "cli_nan.json", '{"K": [[1, 0, 0, NaN]], "L": [[0], [1], [0], [0]], "G": [[1]]}'
        ),
        "short_gains": _write(
            env, "cli_short.json", '{"K": [[1, 0]], "L": [[0], [1]], "G": [[1]]}'
        ),
        "broken": _write(env, "cli_broken.json", '{"K": [[1, 0, 0, 0]], "L": '),
        "edited": _edited_design(env, "cli_edited.json", _double_G, rehash=False),
    }
    return out


CLI_CASES = [
    ("analyze-missing-file", ["analyze", "--gains", "{tmp}/nope.json"], ("nope.json",)),
    ("simulate-broken-json", ["simulate", "--gains", "{broken}"], ("cli_broken.json",)),
    (
        "simulate-edited-design",
        ["simulate", "--gains", "{edited}"],
        ("cli_edited.json", "checksum"),
    ),
    ("analyze-edited-design", ["analyze", "--gains", "{edited}"], ("cli_edited.json", "checksum")),
    ("simulate-nan-in-gains", ["simulate", "--gains", "{nan_gains}"], ("cli_nan.json", "NaN")),
    ("simulate-gains-shape", ["simulate", "--gains", "{short_gains}"], ("cli_short.json", "K")),
    ("simulate-dt-negative", ["simulate", "--dt", "-0.01"], ("--dt",)),
    ("simulate-t-final-inf", ["simulate", "--t-final", "inf"], ("--t-final",)),
    ("simulate-seed-float", ["simulate", "--seed", "1.5"], ("--seed",)),
    ("simulate-unknown-plant", ["simulate", "--plant", "moon"], ("--plant", "moon")),
    (
        "design-out-in-missing-dir",
        ["design", "--alpha", "4", "--out", "{tmp}/no/d.json"],
        ("--out",),
    ),
    ("design-unknown-method", ["design", "--alpha", "4", "--method", "magic"], ("--method",)),
    ("montecarlo-runs-zero", ["montecarlo", "--runs", "0"], ("--runs",)),
    ("montecarlo-window-negative", ["montecarlo", "--runs", "2", "--window", "-1"], ("--window",)),
]


@pytest.mark.parametrize(
    ("argv", "words"), [c[1:] for c in CLI_CASES], ids=[c[0] for c in CLI_CASES]
)
def test_hostile_cli_input_is_one_line_exit_2(env, argv, words):
    files = {k: str(v) for k, v in _cli_files(env).items()}
    argv = [a.format(tmp=env.tmp, **files) for a in argv]
    r = _cli(argv, env.tmp)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.endswith("\n"), r.stderr
    for word in words:
        assert word.format(tmp=env.tmp) in r.stderr, (word, r.stderr)
