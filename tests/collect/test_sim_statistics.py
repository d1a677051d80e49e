"""Long statistics on the real sim: crumple coverage and robustness under random actions."""

import numpy as np
import pytest

from collect import perception as P
from collect import primitives
from collect.cell import SimulationUnstable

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


def workspace_pixels(cell):
    lo, hi = cell.workspace_bounds
    corners = cell.camera.project(np.array([[lo[0], lo[1], 0], [hi[0], hi[1], 0]]))
    return corners.min(0), corners.max(0)


def test_a_thousand_random_actions_stay_physical(cell):
    rng = np.random.default_rng(2026)
    lo, hi = workspace_pixels(cell)
    caught = 0
    start = cell.instabilities
    cell.reset()
    obs = cell.observe()
    for i in range(1000):
        if i % 100 == 0:
            primitives.crumple(cell, rng)
            obs = cell.observe()
        mask = P.garment_mask(obs.rgb)
        p0 = P.sample_pixel(mask, rng)
        if p0 is None:
            cell.reset()
            obs = cell.observe()
            continue
        while True:  # RAND's place: uniform in the workspace, within half its size of the pick
            p1 = rng.uniform(lo, hi)
            if np.all(np.abs(p1 - p0) <= 0.5 * (hi - lo)):
                break
        name = "drop" if i % 50 == 25 else "fold" if i % 10 == 5 else "flatten"
        try:
            primitives.run_primitive(cell, obs, name, p0, p1, rng)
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
