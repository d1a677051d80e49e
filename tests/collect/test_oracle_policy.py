"""ORACLE on the real sim: it flattens crumpled shirts in a handful of actions."""

import numpy as np
import pytest

from collect.cell import primitives
from collect.cell.config import ConfigError
from collect.policies.oracle import OraclePolicy


@pytest.mark.parametrize("episode", [6, 9])
def test_oracle_flattens_a_crumpled_shirt_to_96_percent_in_a_handful_of_actions(cell, episode):
    rng = np.random.default_rng([0, episode])
    cell.reset()
    primitives.crumple(cell, rng)
    policy = OraclePolicy.for_cell(cell)
    policy.reset(rng)
    obs = cell.observe()
    start = obs.coverage
    for actions in range(1, 16):  # noqa: B007 - the count is reported by the assert below
        a = policy.act(obs, cell.privileged(obs.depth))
        primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
        obs = cell.observe()
        if obs.coverage >= 0.96:
            break
    assert start < 0.6 and obs.coverage >= 0.96, actions


def test_bad_oracle_hyperparameters_are_named(cell):
    with pytest.raises(ConfigError, match=r"policy.patch_radius=-1.0: expected > 0.0"):
        OraclePolicy.for_cell(cell, patch_radius=-1.0)


# --- ORACLE_AEP: ORACLE's pick, AEP's place ---------------------------------------------------


def test_oracle_aep_picks_oracles_best_pick_for_aeps_place_and_raises_coverage_from_a_crumple(cell):
    from collect.policies.baselines import edge_pull_place
    from collect.policies.oracle import OracleAEPPolicy

    rng = np.random.default_rng([8, 0])
    cell.reset()
    primitives.crumple(cell, rng)
    policy = OracleAEPPolicy.for_cell(cell)
    policy.reset(rng)
    obs = cell.observe()
    covs = [obs.coverage]
    for step in range(4):
        state = cell.privileged(obs.depth)
        cands = policy.candidates(obs, state)
        oracle_picks = {tuple(np.round(c.pick_px)) for c in policy.oracle.candidates(obs, state)}
        a = policy.act(obs, state)
        if a.primitive == "flatten":
            assert tuple(a.pick_px) in oracle_picks
            # AEP's place for that pick, rounded to a pixel as LP0AP1 rounds its own
            np.testing.assert_array_equal(a.place_px, np.round(edge_pull_place(obs, a.pick_px, policy.params)[0]))
            if step == 0:  # nothing stalled yet: the pick whose AEP pull the rope model scores best
                assert np.array_equal(a.pick_px, cands[0].pick_px) and a.info["gain_m"] == max(c.gain for c in cands)
        primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
        obs = cell.observe()
        covs.append(obs.coverage)
    assert covs[0] < 0.6 and max(covs) >= covs[0] + 0.1, np.round(covs, 3)


def test_oracle_aep_look_ahead_runs_the_best_of_its_trials_and_leaves_the_cell_untouched(cell):
    from collect.policies.oracle import OracleAEPPolicy

    rng = np.random.default_rng([8, 0])
    cell.reset()
    primitives.crumple(cell, rng)
    obs = cell.observe()
    policy = OracleAEPPolicy.for_cell(cell, lookahead=2, explore=2)
    policy.reset(np.random.default_rng(0))
    a = policy.act(obs, cell.privileged(obs.depth))
    np.testing.assert_array_equal(cell.observe().rgb, obs.rgb)  # trials undone
    assert a.info["tried"] == 3
    primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px)
    assert cell.observe().coverage == pytest.approx(a.info["predicted_coverage"])


@pytest.mark.parametrize("name", ["oracle", "oracle_aep"])
def test_oracle_and_oracle_aep_are_refused_alike_without_privileged_state(name):
    from fake_cell import FakeCell

    from collect.compose import policy_class, policy_target

    with pytest.raises(
        ConfigError,
        match=rf"^{name}: needs a simulated cell with privileged state \(a PrivilegedCell\); FakeCell is not one$",
    ):
        policy_class(policy_target(name)).for_cell(FakeCell())


def test_oracle_aep_is_a_registered_policy_with_oracles_model_parameters_and_aeps_place_parameters():
    from omegaconf import OmegaConf

    from collect.compose import compose, policy_names

    assert "oracle_aep" in policy_names()
    cfg = OmegaConf.to_container(compose(["policy=oracle_aep", "policy.lookahead=3", "policy.k_far=30"]).policy)
    assert (
        cfg["_target_"] == "collect.policies.oracle.OracleAEPPolicy.for_cell"
        and cfg["lookahead"] == 3
        and cfg["k_far"] == 30
    )
    assert {"recenter", "recovery", "inlier_tol", "patience"} <= set(cfg) and "min_gain" not in cfg


def test_oracle_aep_pick_labels_are_every_spaced_pick_near_the_best_and_none_on_a_flat_shirt(cell):
    from collect.policies.oracle import (
        NO_PULL_HELPS,
        PICK_LABEL_SPACING_PX,
        PICK_LABEL_TOLERANCE,
        PICK_LABELS_MAX,
        OracleAEPPolicy,
    )

    policy = OracleAEPPolicy.for_cell(cell)
    several = 0
    for episode in range(3):
        cell.reset()
        primitives.crumple(cell, np.random.default_rng([8, episode]))
        obs = cell.observe()
        state = cell.privileged(obs.depth)
        cands = policy.candidates(obs, state)
        labels, reason = policy.pick_labels(obs, state)
        assert reason is None and 1 <= len(labels) <= PICK_LABELS_MAX
        assert (
            np.array_equal(labels[0].pick_px, cands[0].pick_px) and labels[0].gain == cands[0].gain
        )  # the best pick is always a label
        assert all(c.gain >= (1 - PICK_LABEL_TOLERANCE) * cands[0].gain for c in labels)
        gaps = [np.linalg.norm(a.pick_px - b.pick_px) for i, a in enumerate(labels) for b in labels[i + 1 :]]
        assert all(g >= PICK_LABEL_SPACING_PX for g in gaps)
        # a qualifying pick left out is within the spacing of a kept one, or past the cap
        for c in cands:
            if c.gain >= (1 - PICK_LABEL_TOLERANCE) * cands[0].gain and not any(
                np.array_equal(c.pick_px, k.pick_px) for k in labels
            ):
                assert (
                    len(labels) == PICK_LABELS_MAX
                    or min(np.linalg.norm(c.pick_px - k.pick_px) for k in labels) < PICK_LABEL_SPACING_PX
                )
        several += len(labels) > 1
    assert several >= 1  # several picks as good as the best, on some crumple
    cell.reset()  # flat: every AEP pull would pull the shirt out of its shape
    obs = cell.observe()
    assert policy.pick_labels(obs, cell.privileged(obs.depth)) == ([], NO_PULL_HELPS)
