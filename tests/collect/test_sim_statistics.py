"""Long statistics on the real sim: crumple coverage and robustness under random actions."""

import numpy as np
import pytest

from collect import perception as P
from collect import primitives
from collect.cell import SimulationUnstable
from collect.policies import RandomPolicy

pytestmark = pytest.mark.slow


def test_crumple_coverage_matches_the_paper(cell):
    # The paper: 37.5 % +- 14.9 % of flat over 45 crumples.
    covs = []
    for seed in range(45):
        cell.reset()
        primitives.crumple(cell, np.random.default_rng(seed))
        covs.append(P.coverage(P.garment_mask(cell.observe().rgb)))
    covs = np.array(covs)
    print(f"crumple coverage over 45 seeds: {covs.mean():.3f} +- {covs.std():.3f}")
    assert 0.30 <= covs.mean() <= 0.45
    assert covs.std() >= 0.05


def test_a_thousand_random_actions_stay_physical(cell):
    rng = np.random.default_rng(2026)
    policy = RandomPolicy.for_cell(cell)
    policy.reset(rng)
    caught = 0
    start = cell.instabilities
    cell.reset()
    obs = cell.observe()
    for i in range(1000):
        if i % 100 == 0:
            primitives.crumple(cell, rng)
            obs = cell.observe()
        action = policy.act(obs)
        # RAND's pick and place, executed by the three primitives a policy can choose.
        name = "drop" if i % 50 == 25 else "fold" if i % 10 == 5 else action.primitive
        try:
            primitives.run_primitive(cell, obs, name, action.pick_px, action.place_px, rng)
        except SimulationUnstable:
            caught += 1
        v = cell.vertices
        assert np.isfinite(v).all(), f"action {i}: non-finite state kept"
        assert v[:, 2].min() > -2 * cell.config.garment.radius, f"action {i}: cloth below the mat"
        assert np.abs(v[:, :2]).max() < 1.0, f"action {i}: cloth flew off the mat"
        obs = cell.observe()
    print(f"instabilities detected and reset: {caught} in 1000 actions")
    assert cell.instabilities - start == caught  # every one reported, none silently kept
    assert caught <= 5
