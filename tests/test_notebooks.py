"""Run every notebook's code cells in order (no Jupyter kernel needed), with WM_FAST=1."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib.pyplot as plt
import pytest

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch):
    monkeypatch.setenv("WM_FAST", "1")
    cells = json.loads(path.read_text())["cells"]
    code = [("".join(c["source"])) for c in cells if c["cell_type"] == "code"]
    assert code, "a notebook without code"
    namespace: dict = {"__name__": "__notebook__"}
    for i, src in enumerate(code):
        exec(compile(src, f"{path.name}[cell {i}]", "exec"), namespace)  # noqa: S102
    plt.close("all")
    # the walkthrough's own claims: both designs detect the replay
    if path.name == "robot_walkthrough.ipynb":
        assert all(
            r.first_alarm is not None and r.first_alarm >= 70.0
            for r in namespace["results"].values()
        )
        assert namespace["design"].beta / 4.0 >= 0.99
