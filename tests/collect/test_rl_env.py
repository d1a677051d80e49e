"""foldcell/FoldCellPickPlace-v0 as RL libraries use it: Gymnasium's checker, SB3's PPO, async vector
envs, seeds. Everything runs on the real simulated cell, with 1-2 crumple drops to keep resets short."""

import multiprocessing

import cv2
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import collect
from collect.cell.perception import sample_pixel
from collect.interfaces.env import FoldCellPickPlaceEnv

FAST = {"crumple_drops": 1}
MISS = np.array([-1, -1, -1, -1], np.float32)  # pick the image corner: bare mat, nothing grasped


def make(**kw):
    return gym.make(collect.PICK_PLACE_ENV_ID, **{"primitive_config": FAST, **kw})


@pytest.fixture(scope="module")
def rgbd():
    e = make(obs="rgbd", resolution=128)
    yield e
    e.close()


@pytest.mark.parametrize(
    "env_id, kw", [(collect.ENV_ID, {}), (collect.PICK_PLACE_ENV_ID, {"obs": "rgbd", "resolution": 64})]
)
def test_both_env_ids_pass_the_gymnasium_checker(env_id, kw):
    env = gym.make(env_id, primitive_config=FAST, **kw)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def test_rgbd_is_the_letterboxed_image_with_depth_over_its_range(rgbd):
    obs, info = rgbd.reset(seed=2)
    assert rgbd.observation_space == gym.spaces.Box(0, 255, (128, 128, 4), np.uint8) and obs in rgbd.observation_space
    # 640x360 scaled to 128x72, padded with zeros: rows 28..99 hold the image
    assert not obs[:28].any() and not obs[100:].any()
    full = rgbd.unwrapped.cell.observe()
    assert info["coverage"] == full.coverage
    np.testing.assert_array_equal(obs[28:100, :, :3], cv2.resize(full.rgb, (128, 72), interpolation=cv2.INTER_AREA))
    mat = ~full.mask
    # the mat lies at 0.777 m: 255 * (0.777 - 0.5) / 0.3 = 235.5; the shirt is nearer, so darker
    assert abs(float(np.median(obs[28:100, :, 3])) - 255 * (float(np.median(full.depth[mat])) - 0.5) / 0.3) <= 1
    assert obs[28:100, :, 3].min() < 230


def test_mask_is_one_binary_channel_with_the_garment_area():
    env = make(obs="mask", resolution=64)
    try:
        obs, info = env.reset(seed=2)
    finally:
        env.close()
    assert obs.shape == (64, 64, 1) and obs.dtype == np.uint8 and set(np.unique(obs)) == {0, 255}
    # area scales with the square of the resolution: 64/640 per side
    area = np.count_nonzero(obs) / (64 / 640) ** 2
    flat_px = env.unwrapped.cell.perception.flat_px
    assert area == pytest.approx(info["coverage"] * flat_px, rel=0.1)


def test_step_maps_the_action_to_pixels_and_rewards_the_change_in_coverage(rgbd):
    obs, info = rgbd.reset(seed=5)
    env = rgbd.unwrapped
    full = env.cell.observe()
    pick = sample_pixel(full.mask, np.random.default_rng(0))
    place = np.clip(pick + [60, 0], 0, [639, 359])
    to_action = lambda p: p / [639, 359] * 2 - 1  # noqa: E731
    action = np.concatenate([to_action(pick), to_action(place)]).astype(np.float32)
    np.testing.assert_allclose(np.concatenate(env.pixels(action)), np.concatenate([pick, place]), atol=1e-3)
    np.testing.assert_array_equal(np.concatenate(env.pixels([-1, -1, 1, 1])), [0, 0, 639, 359])
    obs2, reward, terminated, truncated, info2 = rgbd.step(action)
    assert info2["grasped"] > 0 and not truncated
    assert reward == pytest.approx(info2["coverage"] - info["coverage"]) and reward != 0
    assert terminated == (info2["coverage"] >= 0.96)


def test_truncated_at_max_actions():
    env = make(obs="mask", resolution=32, max_actions=2)
    try:
        env.reset(seed=1)
        assert env.step(MISS)[2:4] == (False, False)
        _, reward, terminated, truncated, info = env.step(MISS)
    finally:
        env.close()
    assert (terminated, truncated, reward, info["grasped"]) == (False, True, 0.0, 0)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"obs": "depth"}, r"obs='depth': expected one of \['rgb', 'rgbd', 'mask'\]"),
        ({"resolution": 8}, r"resolution=8: expected an integer in \[16, 1024\]"),
        ({"resolution": 64.0}, r"resolution=64.0: expected an integer"),
        ({"max_actions": 0}, r"max_actions=0: expected a positive integer"),
        ({"depth_range": (0.8, 0.5)}, r"depth_range=\(0.8, 0.5\): expected finite \(near, far\)"),
        ({"render_mode": "human"}, r"render_mode='human': expected None or one of \['rgb_array'\]"),
        ({"cell": "sim"}, r"cell='sim': expected a Cell, a cell config mapping or None"),
        ({"primitive_config": {"crumple_drop": 2}}, r"primitive_config: unknown key\(s\) \['crumple_drop'\]"),
        ({"primitive_config": {"crumple_drops": -1}}, r"crumple_drops=-1: expected an integer in \[0, 100\]"),
    ],
)
def test_bad_kwargs_are_refused_in_one_line(kw, message):
    with pytest.raises(ValueError, match=message):
        FoldCellPickPlaceEnv(**kw)


def test_bad_actions_are_refused_in_one_line(rgbd):
    rgbd.reset(seed=1)
    with pytest.raises(ValueError, match=r"action=\[1.5, 0.0, 0.0, 0.0\]: expected 4 finite values in \[-1, 1\]"):
        rgbd.unwrapped.step(np.array([1.5, 0, 0, 0], np.float32))
    with pytest.raises(ValueError, match=r"action shape \(2,\): expected \(4,\)"):
        rgbd.unwrapped.step(np.zeros(2, np.float32))


def run(env, seed, actions):
    obs, info = env.reset(seed=seed)
    frames, rewards = [obs], []
    for a in actions:
        obs, reward, *_ = env.step(a)
        frames.append(obs)
        rewards.append(reward)
    return np.stack(frames), rewards


def test_same_seed_same_observations_and_rewards():
    actions = np.random.default_rng(0).uniform(-0.4, 0.4, (3, 4)).astype(np.float32)  # near the centre: grasps
    a, b = make(obs="rgbd", resolution=64), make(obs="rgbd", resolution=64)
    try:
        frames_a, rewards_a = run(a, 21, actions)
        frames_b, rewards_b = run(b, 21, actions)  # a second cell
        frames_c, _ = run(a, 22, actions[:0])
    finally:
        a.close()
        b.close()
    np.testing.assert_array_equal(frames_a, frames_b)
    assert rewards_a == rewards_b and any(r != 0 for r in rewards_a)
    assert not np.array_equal(frames_a[0], frames_c[0])


def test_async_vector_env_steps_one_cell_per_process(rgbd):
    # The test process has rendered (the rgbd fixture): workers must not be forked from it.
    vec = gym.make_vec(
        collect.PICK_PLACE_ENV_ID,
        num_envs=2,
        vectorization_mode="async",
        vector_kwargs={"context": "spawn"},
        obs="rgbd",
        resolution=128,
        primitive_config=FAST,
    )
    try:
        obs, info = vec.reset(seed=7)
        assert obs.shape == (2, 128, 128, 4) and obs.dtype == np.uint8
        for _ in range(3):
            obs, reward, terminated, truncated, info = vec.step(np.tile(MISS, (2, 1)))
            assert reward.shape == (2,) and info["coverage"].shape == (2,)
    finally:
        vec.close()
    # worker i is seeded seed + i: worker 0 crumpled as this process does with seed 7
    expected, _ = rgbd.reset(seed=7)
    np.testing.assert_array_equal(obs[0], expected)
    assert not np.array_equal(obs[0], obs[1])


@pytest.mark.skipif(
    (multiprocessing.get_start_method(allow_none=True) or multiprocessing.get_all_start_methods()[0]) != "fork",
    reason="the default start method does not fork",
)
def test_forking_after_a_render_fails_in_one_line_rather_than_hanging(rgbd):
    rgbd.reset(seed=0)  # an EGL display is open in this process
    vec = gym.make_vec(
        collect.PICK_PLACE_ENV_ID,
        num_envs=1,
        vectorization_mode="async",
        obs="mask",
        resolution=32,
        primitive_config=FAST,
    )
    try:
        with (
            pytest.warns(UserWarning),
            pytest.raises(
                RuntimeError, match=r"forked after its parent opened a MuJoCo EGL renderer.*'context': 'spawn'"
            ),
        ):
            vec.reset(seed=0)
    finally:
        vec.close()


def test_sb3_ppo_cnn_policy_learns_on_the_cell():
    from stable_baselines3 import PPO

    env = make(obs="rgb", resolution=64, primitive_config={"crumple_drops": 2})
    try:
        model = PPO("CnnPolicy", env, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu")
        model.learn(total_timesteps=32)
    finally:
        env.close()
    assert model.num_timesteps == 32
    action, _ = model.predict(env.observation_space.sample(), deterministic=True)
    assert action in env.action_space
