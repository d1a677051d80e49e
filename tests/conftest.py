"""Shared factories: one simulated cell for the session (each test resets it), seeded generators."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from collect.sim import SimCell


@pytest.fixture(scope="session")
def cell():
    c = SimCell()
    yield c
    c.close()


@pytest.fixture
def flat_cell(cell):
    cell.reset()
    return cell


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
