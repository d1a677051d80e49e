"""ORACLE on the real sim: it flattens crumpled shirts in a handful of actions."""

import numpy as np
import pytest

from collect import primitives
from collect.config import ConfigError
from collect.oracle import OraclePolicy


@pytest.mark.parametrize("episode", [6, 9])
def test_oracle_flattens_a_crumpled_shirt_to_96_percent_in_a_handful_of_actions(cell, episode):
    rng = np.random.default_rng([0, episode])
    cell.reset()
    primitives.crumple(cell, rng)
    policy = OraclePolicy.for_cell(cell)
    policy.reset(rng)
    obs = cell.observe()
    start = obs.coverage
    for actions in range(1, 16):
        a = policy.act(obs, cell.privileged(obs.depth))
        primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
        obs = cell.observe()
        if obs.coverage >= 0.96:
            break
    assert start < 0.6 and obs.coverage >= 0.96, actions


def test_bad_oracle_hyperparameters_are_named(cell):
    with pytest.raises(ConfigError, match=r"policy.patch_radius=-1.0: expected > 0.0"):
        OraclePolicy.for_cell(cell, patch_radius=-1.0)
