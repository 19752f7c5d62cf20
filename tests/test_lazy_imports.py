"""The public names load on first use, and a Monte-Carlo command imports no LMI machinery."""

from __future__ import annotations

import os
import subprocess
import sys

import wmcasadi as wm


def test_every_public_name_resolves_to_what_the_stub_declares():
    names = wm.__all__
    assert "monte_carlo" in names and "plants" in names and "certify" in names
    assert "plotting" not in names  # a star import does not load matplotlib
    for name in names:
        value = getattr(wm, name)
        assert value is not None, name
    assert wm.Scenario.__module__ == "wmcasadi.simulation.scenario"
    assert wm.plants.single_link_robot().n_states == 4
    assert wm.plotting.__name__ == "wmcasadi.plotting"


def test_the_subpackages_are_attributes_as_before():
    # the eager __init__ imported them as a side effect; code reached them as wm.<package>
    for name in ("certify", "design", "detection", "exceptions", "experiments", "gains",
                 "model", "signals", "simulation"):  # fmt: skip
        assert getattr(wm, name).__name__ == f"wmcasadi.{name}"
    assert wm.exceptions.WmcasadiError is wm.WmcasadiError


def test_eager_import_loads_every_name():
    # lazy_loader's switch for debugging: EAGER_IMPORT=1 imports every listed name at once
    code = "import sys, wmcasadi; print('cvxpy' in sys.modules, wmcasadi.plants.__name__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**os.environ, "EAGER_IMPORT": "1"})  # fmt: skip
    assert out.stdout.split() == ["True", "wmcasadi.model.plants"], out.stdout + out.stderr


def test_an_unknown_name_is_an_attribute_error():
    try:
        wm.no_such_name  # noqa: B018
    except AttributeError as exc:
        assert "no_such_name" in str(exc)
    else:
        raise AssertionError("wm.no_such_name resolved")


def test_the_montecarlo_command_imports_no_solver_and_no_optimizer(tmp_path):
    """Neither on import nor while it runs (the paper's gains at a given threshold)."""
    code = (
        "import sys\n"
        "from wmcasadi.cli.main import main\n"
        "main(['montecarlo', '--integrator', 'rk4', '--runs', '4', '--threshold', '0.05',\n"
        "      '--t-final', '4', '--attack-start', '3', '--window', '0.5', '--no-progress',\n"
        "      '--executor', 'serial'])\n"
        "heavy = ('cvxpy', 'clarabel', 'scipy.optimize', 'scipy.stats', 'matplotlib')\n"
        "print(sorted(m for m in sys.modules if m in heavy))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path
    )
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr


def test_using_a_certificate_imports_cvxpy_on_demand():
    code = (
        "import sys, wmcasadi as wm\n"
        "assert 'cvxpy' not in sys.modules\n"
        "wm.detection_gain\n"
        "print('cvxpy' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True", out.stdout + out.stderr
