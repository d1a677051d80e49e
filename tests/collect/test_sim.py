"""Physical plausibility of the simulated cell, checked on the real MuJoCo sim."""

import cv2
import numpy as np
import pytest

from collect.cell import SimulationUnstable, primitives
from collect.cell import perception as P
from collect.cell.garment import KEYPOINT_NAMES
from collect.cell.sim import SimCell


def test_flat_shirt_mask_matches_the_paper_and_the_true_area(flat_cell):
    obs = flat_cell.observe()
    mask_px = obs.coverage_px
    state = flat_cell.privileged(obs.depth)
    assert abs(mask_px - 47_000) <= 0.05 * 47_000
    assert abs(mask_px - state.true_coverage_px) <= 0.02 * state.true_coverage_px
    assert obs.rgb.shape == (360, 640, 3) and obs.rgb.dtype == np.uint8
    assert obs.depth.shape == (360, 640) and obs.depth.dtype == np.float32


@pytest.mark.parametrize(
    "overrides",
    [{"garment": {"color": c}} for c in ("blue", "red", "green", "navy")]
    + [{"camera": {"distance": 0.95, "fovy": 50.0}}, {"camera": {"width": 320, "height": 180}}],
)
def test_every_garment_colour_and_camera_override_keeps_the_flat_shirt_at_100_percent(overrides):
    """Perception comes from the cell (its rendered colours, its flat area), so the mask follows
    the true projected mesh and the flat shirt measures 100 % +- 2 % whatever the colour or camera."""
    with SimCell(overrides) as cell:
        obs = cell.observe()
        truth = cell.true_coverage_mask()
        iou = (obs.mask & truth).sum() / (obs.mask | truth).sum()
        assert iou > 0.97, overrides
        assert abs(obs.coverage - 1.0) <= 0.02 and obs.flat
        cell.reset("crumpled", np.random.default_rng(0), {"crumple_drops": 2})
        crumpled = cell.observe()
        truth = cell.true_coverage_mask()
        assert (crumpled.mask & truth).sum() / (crumpled.mask | truth).sum() > 0.9  # folds and shading too
        assert crumpled.coverage < 0.9


def test_flat_pose_start_is_the_flat_shirt_moved_rigidly(flat_cell):
    rng = np.random.default_rng(4)
    flat_cell.reset("flat_pose", rng)
    v = flat_cell.vertices
    rest = flat_cell.mesh.vertices
    d_now = np.linalg.norm(v[:, None, :2] - v[None, :, :2], axis=2)
    d_rest = np.linalg.norm(rest[:, None] - rest[None], axis=2)
    np.testing.assert_allclose(d_now, d_rest, atol=1e-5)  # rigid
    assert np.abs(v[:, :2] - rest).max() > 0.05  # but moved
    obs = flat_cell.observe()
    assert abs(obs.coverage - 1.0) <= 0.02
    flat_cell.reset("flat_pose", np.random.default_rng(4))
    np.testing.assert_array_equal(flat_cell.vertices, v)  # seeded


def test_keypoints_of_the_flat_shirt_are_visible_where_the_template_puts_them(flat_cell):
    state = flat_cell.privileged()
    assert state.keypoint_visible.all()
    px = dict(zip(KEYPOINT_NAMES, state.keypoint_pixels))
    assert px["collar"][1] < px["left_base"][1]  # collar towards the top of the image
    assert px["left_sleeve"][0] < px["collar"][0] < px["right_sleeve"][0]


def test_deprojection_round_trip_on_mat_and_cloth(flat_cell, rng):
    obs = flat_cell.observe()
    cam = obs.camera
    # Mat points beside the shirt (it spans |x| < 0.27 m); cloth vertices away from its outline,
    # where a pixel's footprint lies wholly on the cloth.
    mat = np.c_[rng.choice([-1, 1], 20) * rng.uniform(0.29, 0.34, 20), rng.uniform(-0.24, 0.24, 20), np.zeros(20)]
    outline = flat_cell.mesh.outline.astype(np.float32)
    inner = [
        i
        for i, v in enumerate(flat_cell.mesh.vertices)
        if cv2.pointPolygonTest(outline, tuple(map(float, v)), True) > 0.01
    ]
    verts = flat_cell.vertices[rng.choice(inner, 20, replace=False)]
    cloth = verts + [0, 0, flat_cell.config.garment.radius]  # the surface the camera sees
    for world in list(mat) + list(cloth):
        px = cam.project(world)
        back = cam.deproject(px, obs.depth)
        assert np.linalg.norm(back - world) < 0.005, (world, back)


def test_same_seed_same_actions_bit_identical(rng):
    def episode():
        c = SimCell()
        try:
            r = np.random.default_rng(7)
            primitives.crumple(c, r, cfg=primitives.PrimitiveConfig(crumple_drops=2))
            obs = c.observe()
            m = obs.mask
            p0 = P.sample_pixel(m, r)
            primitives.pick_and_place(c, obs, p0, p0 + [40, 10])
            out = c.observe()
            return out.rgb, out.depth, c.vertices, out.time
        finally:
            c.close()

    a, b = episode(), episode()
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_pick_beside_the_shirt_changes_nothing(flat_cell):
    obs = flat_cell.observe()
    before = flat_cell.vertices
    result = primitives.pick_and_place(flat_cell, obs, (40, 40), (200, 180))
    assert result.grasped == 0
    np.testing.assert_allclose(flat_cell.vertices, before, atol=1e-3)
    assert flat_cell.observe().coverage_px == obs.coverage_px


def test_pulling_a_corner_moves_it(flat_cell):
    obs = flat_cell.observe()
    state = flat_cell.privileged(obs.depth)
    i = KEYPOINT_NAMES.index("right_base")
    corner_px = state.keypoint_pixels[i]
    start = flat_cell.vertices[state.keypoint_ids["right_base"]]
    target_px = corner_px + [60, 30]
    result = primitives.pick_and_place(flat_cell, obs, corner_px, target_px)
    assert result.grasped > 0
    end = flat_cell.vertices[state.keypoint_ids["right_base"]]
    target = obs.camera.deproject(target_px, obs.depth)
    assert np.linalg.norm(end[:2] - start[:2]) > 0.07  # the 60x30 px pull is ~0.11 m
    assert np.linalg.norm(end[:2] - target[:2]) < 0.04
    assert np.isfinite(flat_cell.vertices).all() and flat_cell.vertices[:, 2].min() > -0.005


@pytest.mark.parametrize("pose", [(0.2, 0.0, 0.0), (0.0, 0.18, 0.0)], ids=["beside the centre", "over the centre"])
def test_recentering_moves_the_centre_of_mass_to_the_workspace_centre(flat_cell, pose):
    """The pick moves by the centre of mass's offset: a shirt lying over the workspace centre moves
    too (a pick placed at the centre would already be there)."""
    flat_cell.lay_flat(pose)
    flat_cell.settle()
    obs = flat_cell.observe()
    center = obs.camera.project((*flat_cell.workspace_center, 0.0))
    before = np.linalg.norm(P.center_of_mass(obs.mask) - center)
    result = primitives.recenter(flat_cell, obs, np.random.default_rng(0))
    after = np.linalg.norm(P.center_of_mass(flat_cell.observe().mask) - center)
    assert result.grasped > 0 and obs.mask[int(result.pick_px[1]), int(result.pick_px[0])]
    assert before > 80 and after < 0.5 * before, (before, after)


def _fold_sleeve_and_touch_the_fold(cell) -> np.ndarray:
    """Fold the right sleeve onto the body; put the tip on the folded layer, well inside the fold
    (the upper-layer vertex with the most upper-layer neighbours). Returns that vertex."""
    obs = cell.observe()
    state = cell.privileged(obs.depth)
    sleeve_px = state.keypoint_pixels[KEYPOINT_NAMES.index("right_sleeve")]
    primitives.pick_and_place(cell, obs, sleeve_px, sleeve_px + [-110, 0], fold=True)
    obs = cell.observe()
    verts = cell.vertices
    upper = np.flatnonzero(verts[:, 2] > 2.5 * cell.config.garment.radius)  # the folded-over sleeve
    assert len(upper) >= 3
    near = np.linalg.norm(verts[upper, None, :2] - verts[None, upper, :2], axis=2) < 0.03
    top = verts[upper[near.sum(1).argmax()]]
    px = obs.camera.project(top + [0, 0, cell.config.garment.radius])
    cell.move_tool(obs.camera.deproject(px, obs.depth))
    return top


def test_flattening_pick_takes_the_top_layer_and_folding_pick_every_layer(flat_cell):
    r = flat_cell.config.garment.radius
    top = _fold_sleeve_and_touch_the_fold(flat_cell)
    top_layer = flat_cell.close_gripper()
    z = flat_cell.vertices[flat_cell.grasped_vertices, 2]
    flat_cell.open_gripper()
    flat_cell.move_tool((*top[:2], 0.0))
    all_layers = flat_cell.close_gripper(layer_depth=0.1)
    z_all = flat_cell.vertices[flat_cell.grasped_vertices, 2]
    flat_cell.open_gripper()
    assert top_layer > 0 and z.min() > 2.5 * r  # only the folded-over layer
    assert all_layers > top_layer and z_all.min() < 1.5 * r  # down to the mat


def test_jaws_that_reach_a_layer_deeper_take_the_layer_under_the_fold_too():
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    overrides = ["cell=sim_fast", "cell.tool.grasp_depth=0.012"]  # two radii: one more layer
    with make_cell(OmegaConf.to_container(compose(overrides).cell, resolve=True)) as c:
        _fold_sleeve_and_touch_the_fold(c)
        r = c.config.garment.radius
        top_only = c.grasp_ids(c.data.mocap_pos[0], c.vertices, layer_depth=r)  # what grasp_depth=0 takes
        c.close_gripper()
        z = c.vertices[c.grasped_vertices, 2]
    assert len(z) > len(top_only) > 0
    assert z.max() - z.min() > 1.5 * r  # a second layer, two radii under the first


def test_a_pinch_that_needs_relief_slides_over_flat_cloth_and_catches_a_fold():
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    with make_cell(
        OmegaConf.to_container(compose(["cell=sim_fast", "cell.tool.pinch_relief=0.006"]).cell, resolve=True)
    ) as c:
        obs = c.observe()
        chest = obs.camera.deproject(obs.camera.project(np.array([0.0, 0.0, 0.0])), obs.depth)
        assert len(c.grasp_ids(chest, c.vertices)) == 0  # the middle of the flat shirt: nothing to catch
        corner = c.vertices[c.mesh.keypoints["right_base"]] + [0, 0, c.config.garment.radius]
        assert len(c.grasp_ids(corner, c.vertices)) > 0  # its free edge, flat too, is caught
        assert len(c.grasp_ids(chest, c.vertices, layer_depth=0.1)) > 0  # a folding pick, pushed down, still takes it
        _fold_sleeve_and_touch_the_fold(c)
        assert c.close_gripper() > 0  # the folded sleeve over the body: a layer's relief
    with make_cell(OmegaConf.to_container(compose(["cell=sim_fast"]).cell, resolve=True)) as plain:
        assert len(plain.grasp_ids(chest, plain.vertices)) > 0  # every pinch holds: the flat cloth is taken


def test_a_flat_hem_is_caught_only_where_the_jaws_land_on_it():
    """With `tool.edge_catch_radius`, a pick beside the hem of the flat shirt (1.5 cm in from a
    corner) slides over it, while one on the corner still catches; without it, both catch."""
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    base = ["cell=sim_fast", "cell.tool.pinch_relief=0.006"]
    for extra, beside_caught in (([], True), (["cell.tool.edge_catch_radius=0.005"], False)):
        with make_cell(OmegaConf.to_container(compose(base + extra).cell, resolve=True)) as c:
            corner = c.vertices[c.mesh.keypoints["right_base"]] + [0, 0, c.config.garment.radius]
            inward = -corner[:2] / np.linalg.norm(corner[:2])  # towards the shirt's middle
            beside = corner + [*(0.015 * inward), 0.0]
            assert len(c.grasp_ids(corner, c.vertices)) > 0
            assert (len(c.grasp_ids(beside, c.vertices)) > 0) == beside_caught, extra


def test_random_recovery_waits_five_actions_after_the_last_one(flat_cell):
    """Coverage falling at every action below 75 %: a recovery at the fifth action, then the next
    only five actions after it, not at every action."""
    from collect.policies.baselines import EdgePullParams, EdgePullPolicy

    policy = EdgePullPolicy(EdgePullParams(recenter=False))
    policy.reset(np.random.default_rng(0))
    kinds = []
    for dy in np.linspace(0.2, 0.32, 13):  # the shirt slides out of view: 72 % down to 40 %
        flat_cell.lay_flat((0.0, dy, 0.0))
        kinds.append(policy.act(flat_cell.observe()).primitive)
    assert [i for i, k in enumerate(kinds) if k == "recover"] == [5, 11], kinds


def test_edge_pull_from_crumpled_usually_raises_coverage(cell):
    from collect.policies.baselines import EdgePullParams, EdgePullPolicy

    rng = np.random.default_rng(3)
    policy = EdgePullPolicy(EdgePullParams(recenter=False, recovery=False))
    policy.reset(rng)
    gains = []
    for _ in range(4):
        cell.reset()
        primitives.crumple(cell, rng)
        obs = cell.observe()
        for _ in range(4):
            cov = obs.coverage
            action = policy.act(obs)
            primitives.pick_and_place(cell, obs, action.pick_px, action.place_px)
            obs = cell.observe()
            gains.append(obs.coverage - cov)
    gains = np.array(gains)
    assert (gains > 0).mean() > 0.5 and gains.mean() > 0.01


@pytest.mark.parametrize(
    "pick, place, needle",
    [
        (
            (700, 100),
            (100, 100),
            r"pick_px=\(700.0, 100.0\): outside the image; expected u in \[0, 639\], v in \[0, 359\]",
        ),
        ((100, 100), (100, -3), r"place_px=\(100.0, -3.0\): outside the image"),
        ((np.nan, 100), (100, 100), r"pick_px=\(nan, 100.0\): expected finite pixel coordinates"),
        ((100,), (100, 100), r"pick_px=\(100,\): expected \(u, v\)"),
    ],
)
def test_bad_pixels_are_refused_and_the_cell_stays_usable(flat_cell, pick, place, needle):
    obs = flat_cell.observe()
    with pytest.raises(ValueError, match=needle):
        primitives.pick_and_place(flat_cell, obs, pick, place)
    result = primitives.pick_and_place(flat_cell, obs, (320, 200), (330, 200))
    assert result.grasped > 0


def test_unknown_primitive_and_bad_tool_targets_are_refused(flat_cell):
    obs = flat_cell.observe()
    with pytest.raises(
        ValueError,
        match=r"primitive='fling': unknown; expected one of \['flatten', 'fold', 'drop', 'recenter', 'recover'\]",
    ):
        primitives.run_primitive(flat_cell, obs, "fling", (1, 1), (2, 2))
    with pytest.raises(ValueError, match="position=.*expected three finite world coordinates"):
        flat_cell.move_tool((0.0, np.inf, 0.1))
    flat_cell.move_tool((0.0, 0.0, 0.2))  # still usable


def test_an_instability_is_reported_and_the_cell_reset(flat_cell):
    flat_cell.data.qvel[:] = 1e3  # a blown-up state, as a NaN-producing contact would leave
    count = flat_cell.instabilities
    with pytest.raises(SimulationUnstable, match="simulation unstable .* the cell was reset"):
        flat_cell.settle()
    assert flat_cell.instabilities == count + 1
    np.testing.assert_allclose(flat_cell.vertices[:, 2], flat_cell.config.garment.radius)  # flat again
    assert flat_cell.observe().coverage_px > 44_000


def test_true_coverage_counts_overlapping_layers_once(cell):
    cell.reset()
    primitives.crumple(cell, np.random.default_rng(0))
    obs = cell.observe()
    mask_px = obs.coverage_px
    true_px = cell.privileged(obs.depth).true_coverage_px
    # Perception sees the union of the layers; it draws the cloth 1-3 % larger (its radius).
    assert 0.9 * mask_px < true_px <= 1.02 * mask_px


def test_snapshot_and_restore_undo_an_action_bit_for_bit(cell, rng):
    cell.reset()
    primitives.crumple(cell, rng, cfg=primitives.PrimitiveConfig(crumple_drops=2))
    obs = cell.observe()
    p0 = P.sample_pixel(obs.mask, rng)
    snap = cell.snapshot()
    primitives.pick_and_place(cell, obs, p0, p0 + [60, -20])
    first = cell.observe()
    assert not np.array_equal(first.rgb, obs.rgb)
    cell.restore(snap)
    again = cell.observe()
    np.testing.assert_array_equal(again.rgb, obs.rgb)
    np.testing.assert_array_equal(again.depth, obs.depth)
    assert again.time == obs.time
    primitives.pick_and_place(cell, obs, p0, p0 + [60, -20])  # the same action from the restored state
    redo = cell.observe()
    np.testing.assert_array_equal(redo.rgb, first.rgb)
    assert redo.time == first.time


def test_self_intersections_finds_a_vertex_pushed_through_the_layer_below(flat_cell):
    import mujoco

    # Lay the left half exactly onto the right one (a fold along x = 0, one layer up): no crossing.
    r = flat_cell.config.garment.radius
    rest = flat_cell.mesh.vertices
    offset = flat_cell.data.qpos.reshape(-1, 3)  # vertex displacement from its rest position
    left = np.flatnonzero(rest[:, 0] < 0)
    offset[left] = np.c_[-2 * rest[left, 0], np.zeros(len(left)), np.full(len(left), 2 * r)]
    mujoco.mj_forward(flat_cell.model, flat_cell.data)
    assert flat_cell.self_intersections() == 0
    # Then push one vertex of the top layer through the bottom one, to below the mat.
    i = left[np.argmin(np.linalg.norm(flat_cell.vertices[left, :2] - [0.08, 0.0], axis=1))]
    offset[i, 2] = -0.01 - r
    mujoco.mj_forward(flat_cell.model, flat_cell.data)
    assert flat_cell.self_intersections() >= 3  # its edges to the top layer's neighbours


def test_seeded_crumples_seldom_pass_the_cloth_through_itself(cell):
    # Which crumples do depends on the CPU (MuJoCo's floating-point path differs between machines),
    # so count over several: at the 6 mm collision radius 1 of these 8 did on one machine (none of the
    # first 5 on others); at 4 mm 4 of them did (up to 16 edges through the other layer).
    through = []
    for episode in range(8):
        cell.reset()
        primitives.crumple(cell, np.random.default_rng([0, episode]))
        through.append(cell.self_intersections())
    assert sum(n > 0 for n in through) <= 2, f"edges through the other layer, per crumple: {through}"


def _grasp_corner(strength: float, grasp_radius: float = 0.025) -> tuple[SimCell, int, np.ndarray, int]:
    """The fast cell with a pinch of `strength`, its jaws closed on the flat shirt's hem corner;
    returns the cell, the corner's vertex and rest position, and what the jaws took."""
    from omegaconf import OmegaConf

    from collect.compose import compose, make_cell

    overrides = ["cell=sim_fast", f"cell.tool.grasp_strength={strength}", f"cell.tool.grasp_radius={grasp_radius}"]
    c = make_cell(OmegaConf.to_container(compose(overrides).cell, resolve=True))
    corner = c.privileged(c.observe().depth).keypoint_ids["right_base"]
    x = c.vertices[corner]
    c.move_tool((x[0], x[1], x[2] + c.config.garment.radius))
    return c, corner, x, c.close_gripper()


def _lift_corner(strength: float, grasp_radius: float = 0.025) -> tuple[SimCell, int, float]:
    """Grasp the flat shirt's hem corner and lift it 0.3 m; returns the cell, what the jaws took and
    the corner's height once up."""
    c, corner, x, held = _grasp_corner(strength, grasp_radius)
    c.move_tool((x[0], x[1], 0.3))
    return c, held, float(c.vertices[corner, 2])


def test_a_thin_pinch_slips_under_the_shirts_weight_and_a_bunch_holds():
    weak, held, z = _lift_corner(0.2)
    assert 1 <= held <= 2 and weak.grasp_slips == 1 and weak.grasped_vertices == []
    weak.settle()
    assert weak.vertices[:, 2].max() < 0.05  # the shirt fell back onto the mat
    strong, held, z = _lift_corner(0.0)  # 0: never slips
    assert strong.grasp_slips == 0 and strong.grasped_vertices and z > 0.25
    bunch, held, z = _lift_corner(0.2, grasp_radius=0.07)  # the same pinch strength, more cloth in the jaws
    assert held > 5 and bunch.grasp_slips == 0 and z > 0.25
    for c in (weak, strong, bunch):
        c.close()


def test_jaws_pressing_held_cloth_onto_the_mat_do_not_slip():
    # A fold lowers the held cloth onto the layer below before letting go: the jaws push it down
    # with their faces, which cannot pull it out of them; only pulls count against the pinch.
    c, corner, x, held = _grasp_corner(0.2)
    assert held >= 1
    c.move_tool((x[0], x[1], 0.03))
    c.move_tool((x[0], x[1], -0.01))  # pressed a centimetre into the mat
    assert c.grasp_slips == 0 and c.grasped_vertices
    assert c.vertices[corner, 2] < x[2] + 0.003  # it was pressed down, not left hanging
    c.close()
