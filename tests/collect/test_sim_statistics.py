"""Long statistics on the real sim: crumple coverage and robustness under random actions.

On the calibrated default cell (`cell=sim`), the one the paper's tables are measured on. Each runs
in two processes (CI has two cores); every process builds its own cell.
"""

import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _default_cell():
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    return make_cell(OmegaConf.to_container(compose().cell, resolve=True))


def _crumple_coverages(seeds: list[int]) -> list[float]:
    from collect.cell import primitives

    cell = _default_cell()
    out = []
    for seed in seeds:
        cell.reset()
        primitives.crumple(cell, np.random.default_rng(seed))
        out.append(cell.observe().coverage)
    cell.close()
    return out


def _random_actions(seed: int, count: int) -> dict:
    """RAND's picks and places through the flatten, fold and drop primitives; what went wrong."""
    from collect.cell import SimulationUnstable, primitives
    from collect.policies.baselines import RandomPolicy

    cell = _default_cell()
    rng = np.random.default_rng(seed)
    policy = RandomPolicy.for_cell(cell)
    policy.reset(rng)
    caught, problems = 0, []
    obs = cell.observe()
    for i in range(count):
        if i % 100 == 0:
            primitives.crumple(cell, rng)
            obs = cell.observe()
        action = policy.act(obs)
        name = "drop" if i % 50 == 25 else "fold" if i % 10 == 5 else action.primitive
        try:
            primitives.run_primitive(cell, obs, name, action.pick_px, action.place_px, rng)
        except SimulationUnstable:
            caught += 1
        v = cell.vertices
        if not np.isfinite(v).all():
            problems.append(f"action {i}: non-finite state kept")
        elif v[:, 2].min() < -2 * cell.config.garment.radius:
            problems.append(f"action {i}: cloth {v[:, 2].min():.3f} m below the mat")
        elif np.abs(v[:, :2]).max() > 1.0:
            problems.append(f"action {i}: cloth flew off the mat")
        obs = cell.observe()
    result = {"caught": caught, "reported": cell.instabilities, "problems": problems}
    cell.close()
    return result


def _pool():
    return ProcessPoolExecutor(2, mp_context=mp.get_context("spawn"))


def test_crumple_coverage_matches_the_paper():
    # The paper: 37.5 % +- 14.9 % of flat over 45 crumples.
    with _pool() as pool:
        covs = np.concatenate(list(pool.map(_crumple_coverages, [list(range(0, 45, 2)), list(range(1, 45, 2))])))
    print(f"crumple coverage over 45 seeds: {covs.mean():.3f} +- {covs.std():.3f}")
    assert len(covs) == 45
    assert 0.30 <= covs.mean() <= 0.45
    # crumples differ from each other, if less than the paper's (14.9 %; the README's calibration table)
    assert covs.std() >= 0.03


def test_a_thousand_random_actions_stay_physical():
    with _pool() as pool:
        results = list(pool.map(_random_actions, [2026, 2027], [500, 500]))
    caught = sum(r["caught"] for r in results)
    print(f"instabilities detected and reset: {caught} in 1000 actions")
    assert [p for r in results for p in r["problems"]] == []
    assert all(r["reported"] == r["caught"] for r in results)  # every one reported, none silently kept
    assert caught <= 5
