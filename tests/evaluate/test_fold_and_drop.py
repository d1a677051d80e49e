"""Folding (the demonstrator, ASM, the fold metrics) on the real sim, and DROP's Q-iteration."""

import numpy as np
import pytest

from collect.cell import perception as P
from collect.policies.folding import FOLD_STEPS, ASMPolicy, FoldDemonstration, FoldError
from collect.recording.rollout import rollout
from evaluate.experiments import drop
from evaluate.reporting.fold_metrics import fold_iou, wrinkle_penalty


@pytest.fixture(scope="module")
def cell():
    """Folding runs on the calibrated cloth (`cell=sim`): on the fast cell's stiff sheet and slippery
    mat a hem fold drags the whole shirt along instead of folding it."""
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    c = make_cell(OmegaConf.to_container(compose([]).cell, resolve=True))
    yield c
    c.close()


@pytest.fixture(scope="module")
def demo(cell):
    return FoldDemonstration.record(cell, {"crumple_drops": 2})


def test_the_demonstration_folds_the_shirt_and_leaves_the_cell_as_it_was(cell, demo):
    cell.reset("flat_pose", np.random.default_rng(9))
    before = cell.vertices
    d = FoldDemonstration.record(cell)
    np.testing.assert_array_equal(cell.vertices, before)  # restored
    # folded in half, sleeves in: about half the flat area
    assert len(d.picks) == len(FOLD_STEPS) and 0.4 < d.perception.coverage(d.goal_mask) < 0.6
    np.testing.assert_array_equal(d.goal_rgb, demo.goal_rgb)  # deterministic


def test_goal_iou_is_invariant_to_a_rigid_move(demo):
    g = demo.goal_mask
    for theta, shift in ((37.0, (20, -15)), (-120.0, (-40, 10)), (181.0, (0, 0))):
        moved = P.warp_mask(g, P.rigid_matrix(theta, P.center_of_mass(g), P.center_of_mass(g) + shift))
        score, t = fold_iou(moved, g)
        assert score >= 0.95 and abs((t["theta_deg"] - theta + 180) % 360 - 180) < 2, (theta, score, t)


def test_asm_recovers_a_known_rotation_within_2_degrees(demo):
    m = demo.template_mask
    for theta in (23.0, 140.0, 301.0):
        rotated = P.warp_mask(m, P.rigid_matrix(theta, P.center_of_mass(m), P.center_of_mass(m) + (30, -10)))
        found, _, _ = P.match_rotation(rotated, m)
        assert abs((found - theta + 180) % 360 - 180) <= 2.0, (theta, found)


def test_asm_folds_shirts_at_random_flat_poses_close_to_the_goal(cell, demo):
    policy = ASMPolicy(demo=demo, workspace=cell.workspace_bounds, primitives={"crumple_drops": 2})
    scores = []
    for i in range(2):
        r = rollout(cell, policy, np.random.default_rng([3, i]), max_actions=10, primitive_config={"crumple_drops": 2})
        assert r.ended == "goal" and r.transitions == len(FOLD_STEPS)
        scores.append(fold_iou(r.last.mask, demo.goal_mask)[0])
    assert min(scores) >= 0.6, scores


def test_against_the_goal_a_fold_scores_far_above_a_crumple(cell, demo):
    # The GOAL must tell a fold from a pile: the best rigid overlay of a crumple on it stays low.
    policy = ASMPolicy(demo=demo, workspace=cell.workspace_bounds, primitives={"crumple_drops": 2})
    folded = rollout(
        cell, policy, np.random.default_rng([4, 0]), max_actions=10, primitive_config={"crumple_drops": 2}
    ).last.mask
    crumples = []
    for i in range(3):
        cell.reset("crumpled", np.random.default_rng([5, i]))
        crumples.append(fold_iou(cell.observe().mask, demo.goal_mask)[0])
    fold = fold_iou(folded, demo.goal_mask)[0]
    assert fold >= 0.8 and max(crumples) <= fold - 0.15, (fold, crumples)


def test_the_wrinkle_penalty_ranks_a_crumpled_shirt_above_a_flat_one(cell, demo):
    flat = wrinkle_penalty(demo.template_rgb, demo.template_mask)
    crumpled = []
    for i in range(3):  # on average: one crumple can be a smooth pile with no edge inside
        cell.reset("crumpled", np.random.default_rng(i))
        o = cell.observe()
        crumpled.append(wrinkle_penalty(o.rgb, o.mask))
    assert np.mean(crumpled) > flat, crumpled
    assert wrinkle_penalty(demo.goal_rgb, demo.goal_mask) > flat  # the folds' edges


def test_a_demonstration_file_round_trips_and_a_bad_one_is_named(demo, tmp_path):
    demo.save(tmp_path / "d.npz")
    back = FoldDemonstration.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(back.picks, demo.picks) and np.testing.assert_array_equal(
        back.goal_rgb, demo.goal_rgb
    )
    (tmp_path / "bad.npz").write_bytes(b"not a demo")
    with pytest.raises(FoldError, match="bad.npz: not a fold demonstration"):
        FoldDemonstration.load(tmp_path / "bad.npz")


def test_q_iteration_on_a_three_state_chain_with_a_known_answer():
    # States 0, 1, 2 (goal). "pnp" moves one state up with probability 1/2 (else stays): 2 actions
    # per state, 4 from state 0. "drop" jumps from anywhere to 1 or 2 with probability 1/2 each:
    # 2 actions expected. So from 0 dropping is best (2 < 4); from 1 either gives 2: ties go to pnp.
    p = np.zeros((2, 3, 3))
    p[0, 0, [0, 1]] = 0.5
    p[0, 1, [1, 2]] = 0.5
    p[0, 2, 2] = 1.0
    p[1, :, 1] = p[1, :, 2] = 0.5
    q, v = drop.q_iteration(p, np.array([False, False, True]))
    np.testing.assert_allclose(v, [-2.0, -2.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(q[0], [-3.0, -2.0, 0.0], atol=1e-6)  # pnp from 0: 1 + 2 more expected
    np.testing.assert_allclose(q[1], [-2.0, -2.0, 0.0], atol=1e-6)


def test_drop_fit_drops_below_a_threshold_when_drops_land_higher_than_slow_pulls():
    rng = np.random.default_rng(0)
    start = rng.uniform(0.2, 0.95, 400)
    pnp = [(s, s + d) for s, d in zip(start, rng.normal(0.02, 0.03, 400))]  # slow, steady pulls
    drops = rng.normal(0.5, 0.05, 200)  # a drop lands near 50 % whatever the start
    f = drop.fit(pnp, list(drops))
    assert 0.3 < f.threshold < 0.55 and all(a == 1 for a in f.policy[: int(0.25 * drop.BINS)])
    assert all(a == 0 for a in f.policy[int(0.6 * drop.BINS) :])
