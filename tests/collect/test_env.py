import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import collect


@pytest.fixture(scope="module")
def env():
    e = gym.make(collect.ENV_ID, primitive_config={"crumple_drops": 2})
    yield e
    e.close()


def test_env_passes_gymnasium_checker(env):
    check_env(env.unwrapped, skip_render_check=True)


def test_step_reward_is_the_change_in_coverage(env):
    obs, info = env.reset(seed=5)
    assert obs["rgb"].shape == (360, 640, 3) and obs["depth"].dtype == np.float32
    mask = env.unwrapped.cell.perception.mask(obs["rgb"])
    pick = collect.cell.perception.sample_pixel(mask, np.random.default_rng(0)).astype(np.float32)
    action = {"primitive": 0, "pick": pick, "place": np.clip(pick + [60, 0], 0, [639, 359]).astype(np.float32)}
    obs2, reward, terminated, truncated, info2 = env.step(action)
    assert reward == pytest.approx(info2["coverage"] - info["coverage"])
    assert info2["result"]["grasped"] > 0 and not truncated


def test_same_seed_same_reset(env):
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    np.testing.assert_array_equal(a["depth"], b["depth"])


def test_unknown_primitive_index_is_refused(env):
    env.reset(seed=1)
    with pytest.raises(ValueError, match=r"action\['primitive'\]=9: expected 0..4"):
        env.step({"primitive": 9, "pick": np.zeros(2, np.float32), "place": np.zeros(2, np.float32)})
