"""Shared factories: one simulated cell for the session (each test resets it), seeded generators."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from collect.compose import compose, make_cell


def fast_cell():
    """The fast cell (`cell=sim_fast`): the stiffer cloth the tests of primitives, ORACLE and
    perception were written on, and quicker to settle. Tests of the calibrated default compose `cell=sim`."""
    from omegaconf import OmegaConf

    return make_cell(OmegaConf.to_container(compose(["cell=sim_fast"]).cell, resolve=True))


@pytest.fixture(scope="session")
def cell():
    c = fast_cell()
    yield c
    c.close()


@pytest.fixture
def flat_cell(cell):
    cell.reset()
    return cell


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
