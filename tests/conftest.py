"""Shared fixtures: the paper's robot, a 3-state plant and a seeded generator."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib
import numpy as np
import pytest

import wmcasadi as wm

matplotlib.use("Agg")


@pytest.fixture(scope="session")
def robot() -> wm.Plant:
    return wm.plants.single_link_robot()


@pytest.fixture(scope="session")
def three_state() -> wm.Plant:
    return wm.plants.three_state_example()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under mutmut, run a mutant's tests fastest first (durations of mutmut's stats run).

    mutmut runs them with ``-x``, so a killed mutant costs only the tests up to its first failure;
    in the given order it often ran minutes of LMI tests before a 10 ms test that kills it.
    """
    stats = Path(__file__).parent.parent / "mutmut-stats.json"
    if "MUTANT_UNDER_TEST" not in os.environ or not stats.is_file():
        return
    duration = json.loads(stats.read_text())["duration_by_test"]
    items.sort(key=lambda item: duration.get(item.nodeid, float("inf")))
