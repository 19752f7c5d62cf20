"""Shared fixtures: the paper's robot, a 3-state plant and a seeded generator."""

from __future__ import annotations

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
