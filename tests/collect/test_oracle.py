"""ORACLE on the real sim: flattens crumples, unfolds a fold first, names bad hyperparameters."""

import numpy as np
import pytest

from collect.cell import primitives
from collect.cell.config import ConfigError
from collect.policies.oracle import OracleParams, OraclePolicy, evaluate_oracle


def coverage(obs) -> float:
    return obs.coverage


@pytest.mark.parametrize("seed", [5, 8, 9])
def test_oracle_flattens_a_seeded_crumple_within_15_actions(cell, seed):
    rng = np.random.default_rng([seed, 0])
    cell.reset()
    primitives.crumple(cell, rng)
    policy = OraclePolicy.for_cell(cell)
    policy.reset(rng)
    obs = cell.observe()
    covs = [coverage(obs)]
    while covs[-1] < 0.96 and len(covs) <= 15:
        a = policy.act(obs, cell.privileged(obs.depth))
        assert a.primitive == "flatten"
        primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px, rng)
        obs = cell.observe()
        covs.append(coverage(obs))
    assert covs[0] < 0.6 and covs[-1] >= 0.96, np.round(covs, 3)


@pytest.mark.parametrize(
    "pick, place", [((0.22, 0.07), (0.05, 0.07)), ((0.14, -0.18), (0.02, -0.04))], ids=["sleeve", "corner"]
)
def test_first_action_picks_the_folded_part_and_unfolds_it(flat_cell, pick, place):
    cam = flat_cell.camera
    obs = flat_cell.observe()
    primitives.run_primitive(flat_cell, obs, "flatten", cam.project((*pick, 0.0)), cam.project((*place, 0.0)))
    obs = flat_cell.observe()
    state = flat_cell.privileged(obs.depth)
    folded = np.linalg.norm(state.vertices[:, :2] - flat_cell.mesh.vertices, axis=1) > 0.05
    before = coverage(obs)
    assert folded.sum() >= 2 and before < 0.93

    policy = OraclePolicy.for_cell(flat_cell)
    policy.reset(np.random.default_rng(0))
    a = policy.act(obs, state)
    grasp = policy.grasp(cam.deproject(a.pick_px, obs.depth), state.vertices)
    assert len(grasp) and folded[grasp].all(), (grasp, np.flatnonzero(folded))
    primitives.run_primitive(flat_cell, obs, a.primitive, a.pick_px, a.place_px)
    assert coverage(flat_cell.observe()) >= max(before + 0.04, 0.96)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"inlier_tol": 0.0}, r"policy.inlier_tol=0.0: expected > 0.0 and <= 0.2"),
        ({"margin": -0.1}, r"policy.margin=-0.1: expected >= 0.0 and <= 0.2"),
        ({"explore": 0}, r"policy.explore=0: expected >= 1"),
        ({"patience": 2.5}, r"policy.patience=2.5: expected an integer"),
        ({"height_weight": float("nan")}, r"policy.height_weight=nan: expected a number"),
        ({"lookahead": True}, r"policy.lookahead=True: expected an integer"),
        ({"radius": 0.01}, r"policy: unknown key\(s\) \['radius'\]"),
    ],
)
def test_bad_hyperparameter_raises_config_error_naming_it(cell, kwargs, message):
    with pytest.raises(ConfigError, match=message):
        OraclePolicy.for_cell(cell, **kwargs)


def test_config_lists_the_hyperparameters(cell):
    cfg = OraclePolicy.for_cell(cell, inlier_tol=0.03).config()
    assert (
        cfg["name"] == "oracle"
        and cfg["inlier_tol"] == 0.03
        and cfg["lookahead"] == 0
        and set(cfg) == {"name", *OracleParams.__dataclass_fields__}
    )


def test_look_ahead_tries_pulls_on_the_sim_leaves_it_untouched_and_beats_the_model_alone(cell):
    """On a seeded crumple the look-ahead's action must do at least as well as the rope model's own
    pick (it is among those tried) and the trials must leave the cell exactly as it was."""
    rng = np.random.default_rng([8, 0])
    cell.reset()
    primitives.crumple(cell, rng)
    obs = cell.observe()
    state = cell.privileged(obs.depth)
    model_only = OraclePolicy.for_cell(cell)
    model_only.reset(np.random.default_rng(0))
    looking = OraclePolicy.for_cell(cell, lookahead=3)
    looking.reset(np.random.default_rng(0))
    a = looking.act(obs, state)
    np.testing.assert_array_equal(cell.observe().rgb, obs.rgb)  # trials undone
    assert a.info["tried"] >= 4
    snap = cell.snapshot()
    b = model_only.act(obs, state)
    primitives.run_primitive(cell, obs, b.primitive, b.pick_px, b.place_px)
    by_model = coverage(cell.observe())
    cell.restore(snap)
    primitives.run_primitive(cell, obs, a.primitive, a.pick_px, a.place_px)
    achieved = coverage(cell.observe())
    assert achieved == pytest.approx(a.info["predicted_coverage"]) and achieved >= by_model


def test_oracle_needs_a_privileged_cell():
    from fake_cell import FakeCell

    with pytest.raises(ConfigError, match="oracle: needs a simulated cell with privileged state"):
        OraclePolicy.for_cell(FakeCell())


def test_evaluate_oracle_reports_each_episode():
    r = evaluate_oracle(episodes=1, max_actions=1, seed=3)
    assert set(r) == {"actions_to_flat", "mean_actions", "success_rate", "final_coverage"}
    assert len(r["actions_to_flat"]) == len(r["final_coverage"]) == 1
    assert r["actions_to_flat"][0] in (None, 0, 1) and r["success_rate"] == (r["actions_to_flat"][0] is not None)
    assert 0.0 < r["final_coverage"][0] <= 1.1
