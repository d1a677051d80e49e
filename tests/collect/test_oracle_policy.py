"""ORACLE on the real sim: it flattens crumpled shirts in a handful of actions."""

import numpy as np
import pytest

from collect import perception, primitives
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
    start = perception.coverage(perception.garment_mask(obs.rgb))
    for actions in range(1, 16):
        a = policy.act(obs, cell.privileged(obs.depth))
        primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
        obs = cell.observe()
        if perception.coverage(perception.garment_mask(obs.rgb)) >= 0.96:
            break
    assert start < 0.6 and perception.coverage(perception.garment_mask(obs.rgb)) >= 0.96, actions


def test_bad_oracle_hyperparameters_are_named(cell):
    with pytest.raises(ConfigError, match=r"oracle.radius=-1.0: expected a value in"):
        OraclePolicy.for_cell(cell, radius=-1.0)
    with pytest.raises(ConfigError, match="oracle.template_xy"):
        OraclePolicy(np.zeros((2, 2)))
