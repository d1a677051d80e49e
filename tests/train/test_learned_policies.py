"""KP, IDYN and LP0LP1: their geometry on exact inputs, and each from a real trained checkpoint on the sim cell."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from sim_perception import garment_mask

from collect.cell import perception, primitives
from collect.cell.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES
from collect.cell.template import FlatTemplate, TemplateError
from collect.policies.baselines import edge_pull_place
from datasets.augment import transform_points
from datasets.labels import add_labels, iter_observations
from train.learned_policies import (
    AASMPolicy,
    CheckpointError,
    IDYNPolicy,
    KPPolicy,
    LP0AP1Policy,
    LP0LP1Policy,
    fit_template_rotation,
    heatmap_points,
    on_image,
    onto_garment,
    to_image,
)

ROOT = Path(__file__).resolve().parents[2]
QUICK = [
    "model.net.backbone=resnet18",
    "data.resolution=64",
    "data.num_workers=0",
    "trainer.max_epochs=1",
    "data.val_fraction=0.3",
]
CLASSES = np.array([KEYPOINT_CLASSES[k] for k in KEYPOINT_NAMES])


def rotate(points, theta, about):
    r = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    return (np.asarray(points) - about) @ r.T + about


@pytest.fixture(scope="module")
def template(cell):
    return FlatTemplate.of_cell(cell)


@pytest.fixture(scope="module")
def checkpoints(labelled_dataset, tmp_path_factory):
    """kp_fcn, idyn, fold_fcn and pick_fcn trained one epoch on a real labelled RAND dataset (plus fold labels)."""
    base = tmp_path_factory.mktemp("learned")
    ds = base / "ds"
    shutil.copytree(labelled_dataset, ds)
    rows = []
    for ep, k, png, *_ in iter_observations(ds):
        mask = garment_mask(perception_rgb(png))
        com = perception.center_of_mass(mask)
        rows.append(
            dict(
                episode_id=ep["episode_id"],
                obs_index=k,
                kind="fold",
                u=float(com[0]),
                v=float(com[1]),
                u2=float(com[0]) + 40.0,
                v2=float(com[1]),
                source="human",
                labeler="test",
                round=0,
                visible=True,
            )
        )
    add_labels(ds, rows, "folds")
    models = ("kp_fcn", "idyn", "fold_fcn", "pick_fcn")
    # Side by side: most of a one-epoch run is starting Python and loading torch and Lightning.
    runs = {
        m: subprocess.Popen(
            [sys.executable, "-m", "train", f"model={m}", f"data.path={ds}", f"hydra.run.dir={base / m}", *QUICK],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for m in models
    }
    out = {}
    for model, proc in runs.items():
        _, err = proc.communicate(timeout=900)
        assert proc.returncode == 0, err[-3000:]
        assert json.loads((base / model / "metrics.json").read_text())["model"] == model
        out[model] = str(base / model / "checkpoints" / "best.ckpt")
    return out


def perception_rgb(png: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1].copy()


# --- geometry -------------------------------------------------------------------------------


def test_the_flat_template_is_the_flat_shirt_with_its_keypoints(cell, template, tmp_path):
    cell.reset()
    obs = cell.observe()
    assert np.array_equal(template.rgb, obs.rgb)
    np.testing.assert_allclose(template.keypoints_px, cell.privileged(obs.depth).keypoint_pixels)
    assert template.perception.coverage(template.mask) > 0.95
    template.save(tmp_path / "t.npz")
    back = FlatTemplate.load(tmp_path / "t.npz")
    assert np.array_equal(back.rgb, template.rgb) and np.array_equal(back.keypoints_px, template.keypoints_px)
    np.savez(
        tmp_path / "bad.npz",
        rgb=template.rgb,
        keypoints_px=template.keypoints_px[:3],
        keypoint_names=np.array(KEYPOINT_NAMES),
        perception=np.array(json.dumps(template.perception.to_dict())),
    )
    with pytest.raises(TemplateError, match=r"bad.npz: template keypoints_px: expected 5 finite"):
        FlatTemplate.load(tmp_path / "bad.npz")
    with pytest.raises(TemplateError, match="no such file"):
        FlatTemplate.load(tmp_path / "missing.npz")


def test_template_fit_recovers_a_rotation_from_partial_keypoints_with_sleeves_either_way_round(template):
    com = template.com + np.array([37.0, -12.0])
    for theta in (0.4, -1.3, 2.9):
        seen = rotate(template.keypoints_px - template.com + com, theta, com)
        keep = [0, 2, 1, 4]  # collar, the sleeves listed the other way round, one base corner
        targets, fitted, cost = fit_template_rotation(
            seen[keep], CLASSES[keep], template.keypoints_px, CLASSES, com, template.com
        )
        assert abs(np.angle(np.exp(1j * (fitted - theta)))) < 1e-9 and cost < 1e-12
        np.testing.assert_allclose(targets, seen[keep], atol=1e-9)
    # one keypoint moved away: the fit keeps the others and that one has the largest error
    seen = rotate(template.keypoints_px - template.com + com, 0.4, com)
    moved = seen.copy()
    moved[3] += [-60.0, 45.0]
    targets, _, _ = fit_template_rotation(moved, CLASSES, template.keypoints_px, CLASSES, com, template.com)
    assert int(np.linalg.norm(moved - targets, axis=1).argmax()) == 3


def test_heatmap_points_threshold_cap_and_separation():
    heat = np.zeros((64, 64), np.float32)
    for (u, v), peak in (((10, 10), 0.9), ((50, 20), 0.6), ((30, 50), 0.3), ((12, 12), 0.5), ((40, 40), 0.15)):
        yy, xx = np.mgrid[:64, :64]
        heat = np.maximum(heat, peak * np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / 8.0))
    pts = heatmap_points(heat, 0.2, 5, 4.0)
    assert pts.tolist() == [
        [10, 10],
        [50, 20],
        [30, 50],
    ]  # (12, 12) is within 4 px of a stronger one; (40, 40) is below 0.2
    assert heatmap_points(heat, 0.2, 2, 4.0).tolist() == [[10, 10], [50, 20]]
    assert len(heatmap_points(heat, 0.95, 2, 4.0)) == 0


def test_a_pick_off_the_garment_moves_to_the_nearest_garment_pixel(template):
    mask = template.mask
    vs, us = np.nonzero(mask)
    outside = np.array([us.min() - 15.0, vs[us.argmin()]])
    moved = onto_garment(mask, outside)
    assert mask[int(moved[1]), int(moved[0])] and np.linalg.norm(moved - outside) < 16.5
    inside = np.array([float(us[0]), float(vs[0])])
    assert onto_garment(mask, inside) is inside


def test_kp_planning_pulls_the_displaced_corner_towards_its_place_with_true_keypoints(cell, template):
    """KP's planning half on the real cell: fold a base corner in, give the fit the true visible
    keypoints; the keypoint with the largest error must be that corner, and pulling it to its
    place on the fitted template must bring it at least halfway there."""
    cell.reset()
    cam = cell.camera
    obs = cell.observe()
    primitives.run_primitive(cell, obs, "flatten", cam.project((0.14, -0.18, 0.0)), cam.project((0.02, -0.04, 0.0)))
    obs = cell.observe()
    state = cell.privileged(obs.depth)
    vis = state.keypoint_visible
    mask = garment_mask(obs.rgb)
    pts, cls = state.keypoint_pixels[vis], CLASSES[vis]
    targets, _, _ = fit_template_rotation(
        pts, cls, template.keypoints_px, CLASSES, perception.center_of_mass(mask), template.com
    )
    err = np.linalg.norm(pts - targets, axis=1)
    j = int(err.argmax())
    moved = np.flatnonzero(vis)[j]
    assert KEYPOINT_NAMES[moved] == "right_base" and err[j] > 60, err
    primitives.pick_and_place(cell, obs, onto_garment(mask, np.round(pts[j])), np.round(targets[j]))
    assert np.linalg.norm(cell.privileged().keypoint_pixels[moved] - targets[j]) < err[j] / 2


# --- from real checkpoints ------------------------------------------------------------------


def crumpled(cell, seed):
    rng = np.random.default_rng(seed)
    cell.reset()
    primitives.crumple(cell, rng, cfg=primitives.PrimitiveConfig(crumple_drops=2))
    return rng, cell.observe()


def test_kp_and_idyn_from_checkpoints_act_on_the_sim_cell(checkpoints, cell):
    # KP with every heatmap maximum a keypoint and none "in place": its pull must be a keypoint's.
    kp_any = {"threshold": 1e-9, "min_error_px": 0.0}
    for cls, ckpt, extra in ((KPPolicy, checkpoints["kp_fcn"], kp_any), (IDYNPolicy, checkpoints["idyn"], {})):
        policy = cls.for_cell(cell, ckpt=ckpt, recenter=False, recovery=False, **extra)
        rng, obs = crumpled(cell, 3)
        policy.reset(rng)
        action = policy.act(obs)
        mask = garment_mask(obs.rgb)
        if cls is KPPolicy:
            pts, _ = policy.keypoints(obs.rgb)
            assert action.info["pick"] == "keypoint" and len(pts) > 0  # a detected keypoint, moved onto the garment
            assert any(np.array_equal(action.pick_px, onto_garment(mask, on_image(obs, q))) for q in pts)
        else:  # IDYN's pick is the model's own, moved onto the garment
            model_pick, model_place = policy.predict(obs.rgb)
            np.testing.assert_allclose(action.info["model_pick"], model_pick)
            np.testing.assert_allclose(action.pick_px, onto_garment(mask, on_image(obs, model_pick)))
            np.testing.assert_allclose(action.place_px, on_image(obs, model_place))
        assert action.primitive == "flatten" and mask[int(action.pick_px[1]), int(action.pick_px[0])]
        assert 0 <= action.place_px[0] < 640 and 0 <= action.place_px[1] < 360
        result = primitives.run_primitive(cell, obs, action.primitive, action.pick_px, action.place_px, rng)
        assert result.primitive == "flatten" and np.isfinite(cell.vertices).all()
    kp = KPPolicy.for_cell(cell, ckpt=checkpoints["kp_fcn"])
    pts, classes = kp.keypoints(obs.rgb)
    assert len(pts) <= 5 and all((classes == c).sum() <= cap for c, cap in enumerate((1, 2, 2)))


def test_a_asm_folds_once_its_flattening_budget_is_spent_short_of_the_threshold(checkpoints, cell):
    policy = AASMPolicy.for_cell(cell, ckpt=checkpoints["pick_fcn"], flatten_actions=2, recenter=False, recovery=False)
    rng, obs = crumpled(cell, 5)
    policy.reset(rng)
    phases = []
    for _ in range(3):
        assert not obs.flat  # still short of C: only the budget can start the fold
        action = policy.act(obs)
        phases.append((action.info["phase"], action.primitive))
        primitives.run_primitive(cell, obs, action.primitive, action.pick_px, action.place_px, rng)
        obs = cell.observe()
    assert phases == [("flatten", "flatten"), ("flatten", "flatten"), ("fold", "fold")]


def test_lp0lp1_episodes_are_the_demonstrations_folds_from_the_flat_shirt_through_collect(checkpoints, tmp_path):
    from collect.policies.folding import FOLD_STEPS

    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "collect",
            "lp0lp1",
            "--n",
            str(2 * len(FOLD_STEPS)),
            "--ckpt",
            checkpoints["fold_fcn"],
            "--workers",
            "1",
            "--out",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    from collect.recording.log import read_episode

    paths = sorted((out / "episodes").glob("*.mcap"))
    assert len(paths) == 2  # each episode ends after its folds
    for path in paths:
        ep = read_episode(path)
        assert [s.action["primitive"] for s in ep.steps] == ["fold"] * len(FOLD_STEPS)
        assert ep.steps[0].record["coverage_before"] > 0.95  # folding starts from the flat shirt


def test_learned_policies_refuse_other_checkpoints(checkpoints, cell, template):
    with pytest.raises(CheckpointError, match=r"a 'idyn' checkpoint; this policy needs one of \['kp_fcn'\]"):
        KPPolicy({"ckpt": checkpoints["idyn"]}, template=template)
    with pytest.raises(CheckpointError, match=r"a 'kp_fcn' checkpoint; this policy needs one of \['fold_fcn'\]"):
        LP0LP1Policy({"ckpt": checkpoints["kp_fcn"]})
    with pytest.raises(CheckpointError, match=r"a 'fold_fcn' checkpoint; this policy needs one of \['idyn'\]"):
        IDYNPolicy({"ckpt": checkpoints["fold_fcn"]}, template=template)


def test_a_dagger_recipe_trains_between_rounds_and_rolls_out_the_new_checkpoint(tmp_path):
    """The LP0AP1 recipe's shape, small: demonstrations, train, one round with the trained policy."""
    recipe = tmp_path / "recipe.yaml"
    recipe.write_text(
        "demonstrations: {policy: oracle, labeler: oracle, n: 8, overrides: [primitives.crumple_drops=2]}\n"
        "rounds:\n  - {policy: lp0ap1, labeler: oracle, n: 3, overrides: [primitives.crumple_drops=2]}\n"
        f"train: {{_target_: train.run.train_round, overrides: [experiment=lp0ap1], out_root: "
        f"'{tmp_path / 'train'}'}}\n"
    )
    cmd = [
        sys.executable,
        "-m",
        "datasets",
        "dagger",
        "--recipe",
        str(recipe),
        "--out",
        str(tmp_path / "ds"),
        "--runs",
        str(tmp_path / "runs"),
        *[f"--train-override={o}" for o in QUICK],
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "train" / "ds-r0" / "checkpoints" / "best.ckpt").is_file()
    cfg = (tmp_path / "train" / "ds-r0" / "config.yaml").read_text()
    assert "backbone: resnet18" in cfg and "max_epochs: 1" in cfg  # the recipe's experiment with the CPU overrides
    manifest = json.loads((tmp_path / "ds-r1" / "manifest.json").read_text())
    assert manifest["aggregates_rounds"] == [0, 1]
    from collect.recording.log import read_episode

    rolled = [read_episode(p) for p in sorted((tmp_path / "runs").rglob("*.mcap"))]
    lp = [s for ep in rolled for s in ep.steps if s.action["policy"] == "lp0ap1"]
    assert len(lp) == 3  # round 1 ran the checkpoint trained on round 0
    again = subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=300
    )  # a finished recipe: every version kept
    assert again.returncode == 0 and again.stdout.count("(kept from an earlier run)") == 2, again.stdout + again.stderr


def test_crl_recentres_an_off_centre_shirt_as_the_other_flattening_policies_do(cell, tmp_path):
    from train.bench_crl import write_checkpoint
    from train.learned_policies import CRLPolicy

    ckpt = tmp_path / "crl.ckpt"
    write_checkpoint(ckpt, "resnet18", 64)  # random weights: the supervision does not depend on them
    cell.lay_flat((0.2, 0.0, 0.0))  # its centre of mass some 120 px right of the workspace centre
    obs = cell.observe()
    for recenter, expected in ((True, "recenter"), (False, "flatten")):
        policy = CRLPolicy.for_cell(cell, ckpt=str(ckpt), samples=64, recenter=recenter)
        policy.reset(np.random.default_rng(0))
        assert policy.act(obs).primitive == expected


# --- LP0AP1's pick rules --------------------------------------------------------------------


@pytest.fixture(scope="module")
def pick_ckpt(tmp_path_factory):
    """An untrained pick_fcn checkpoint: the rules are tested on heatmaps made for them."""
    import torch

    from train.checkpoints import weights_sha256
    from train.models import HeatmapFCN

    torch.manual_seed(0)
    weights = HeatmapFCN(1, "resnet18").state_dict()
    meta = {
        "model": "pick_fcn",
        "net": {"out_channels": 1, "backbone": "resnet18", "pretrained": None},
        "resolution": 64,
        "crop": 360,
        "weights_sha256": weights_sha256(weights),
    }
    path = tmp_path_factory.mktemp("pick") / "pick_fcn.ckpt"
    torch.save({"state_dict": {f"model.{k}": v for k, v in weights.items()}, "foldcell": meta}, path)
    return str(path)


def lp0ap1(cell, ckpt, seed=0, **params):
    policy = LP0AP1Policy.for_cell(cell, ckpt=ckpt, recenter=False, recovery=False, **params)
    policy.reset(np.random.default_rng(seed))
    return policy


def inside_outline_px(mask, p) -> float:
    """How far pixel `p` lies inside the garment's outline (its distance to the nearest mat pixel)."""
    return float(np.linalg.norm(np.asarray(p) - perception.nearest_background(mask, p)))


def below_the_hem(obs, m, shape):
    """Heatmap pixels: the first one below the flat shirt's straight hem (its image point on the mat)
    under the centre of mass, and the one above it (on the garment)."""
    com = perception.center_of_mass(obs.mask)
    hu, hv = np.round(transform_points(m, [com], (1, 1))[0][0]).astype(int)
    for v in range(hv, shape[0]):
        u_img, v_img = on_image(obs, to_image(m, [[hu, v]])[0]).astype(int)
        if not obs.mask[v_img, u_img]:
            return (hu, v), (hu, v - 1)
    raise AssertionError("no mat below the hem in the heatmap's view")


def test_paper_code_samples_only_the_heatmap_on_the_garment_where_the_text_rule_samples_all_of_it(cell, pick_ckpt):
    cell.reset()
    obs = cell.observe()
    policy = lp0ap1(cell, pick_ckpt, pick_rule="paper_code")
    _, m = policy.heatmap(obs.rgb)
    off, on = below_the_hem(obs, m, (64, 64))
    heat = np.zeros((64, 64))
    heat[off[1], off[0]], heat[on[1], on[0]] = 0.9, 0.3  # the stronger peak on the mat
    policy.heatmap = lambda rgb: (heat, m)
    sample = lp0ap1(cell, pick_ckpt)
    sample.heatmap = policy.heatmap
    chosen = {"paper_code": set(), "sample": set()}
    for _ in range(20):
        a, b = policy.act(obs), sample.act(obs)
        assert a.info["pick_rule"] == "paper_code" and a.info["fallback"] is False and b.info["pick_rule"] == "sample"
        chosen["paper_code"].add(tuple(a.info["heatmap_px"]))
        chosen["sample"].add(tuple(b.info["heatmap_px"]))
        assert obs.mask[int(a.pick_px[1]), int(a.pick_px[0])] and inside_outline_px(obs.mask, a.pick_px) >= 15
    assert chosen == {"paper_code": {on}, "sample": {on, off}}


def test_paper_code_falls_back_to_the_argmax_on_the_garment_and_picks_15_px_inside_the_outline(cell, pick_ckpt):
    cell.reset()
    obs = cell.observe()
    policy = lp0ap1(cell, pick_ckpt, pick_rule="paper_code")
    _, m = policy.heatmap(obs.rgb)
    off, on = below_the_hem(obs, m, (64, 64))
    heat = np.full((64, 64), 0.05)
    heat[off[1], off[0]], heat[on[1], on[0]] = 0.9, 0.08  # only the peak on the mat passes 0.1
    policy.heatmap = lambda rgb: (heat, m)
    a = policy.act(obs)
    assert a.info["fallback"] is True and a.info["pick"].startswith("argmax") and tuple(a.info["heatmap_px"]) == on
    aimed = on_image(obs, to_image(m, [on])[0])
    assert a.info["aimed_px"] == aimed.tolist() and inside_outline_px(obs.mask, aimed) < 15
    assert obs.mask[int(a.pick_px[1]), int(a.pick_px[0])] and inside_outline_px(obs.mask, a.pick_px) >= 15
    assert a.pick_px[1] < aimed[1]  # moved up, away from the hem
    # The place is AEP's for the aimed pick, as the paper's code computes it before moving the pick in.
    np.testing.assert_array_equal(a.place_px, on_image(obs, edge_pull_place(obs, aimed, policy.params)[0]))
    # The text's rule on the same heatmap samples the peak on the mat and snaps it onto the hem.
    sample = lp0ap1(cell, pick_ckpt)
    sample.heatmap = policy.heatmap
    b = sample.act(obs)
    assert tuple(b.info["heatmap_px"]) == off and b.info["fallback"] is False
    assert obs.mask[int(b.pick_px[1]), int(b.pick_px[0])] and inside_outline_px(obs.mask, b.pick_px) < 15


def test_the_sample_rule_is_the_default_and_unchanged(cell, pick_ckpt):
    rng, obs = crumpled(cell, 3)
    policy = lp0ap1(cell, pick_ckpt, seed=7)
    assert policy.params.pick_rule == "sample"
    a = policy.act(obs)
    # the rule as it always was: the whole heatmap above 0.1, sampled by intensity, snapped onto the garment
    heat, m = policy.heatmap(obs.rgb)
    p = np.where(heat > 0.1, heat, 0.0).ravel()
    i = int(np.random.default_rng(7).choice(len(p), p=p / p.sum()))
    pick = onto_garment(obs.mask, on_image(obs, to_image(m, [[i % 64, i // 64]])[0]))
    np.testing.assert_array_equal(a.pick_px, pick)
    np.testing.assert_array_equal(a.place_px, on_image(obs, edge_pull_place(obs, pick, policy.params)[0]))
    assert a.info["pick"] == "heatmap" and a.info["pick_rule"] == "sample" and a.info["fallback"] is False
    empty = lp0ap1(cell, pick_ckpt, threshold=1.0).act(obs)  # nothing passes: AEP's pull, as before
    assert empty.info["pick"] == "aep (empty heatmap)" and empty.info["fallback"] is True


def test_an_unknown_pick_rule_is_refused_naming_it_and_the_choices(cell, pick_ckpt):
    from collect.cell.config import ConfigError

    with pytest.raises(ConfigError, match=r"policy.pick_rule='argmax': expected one of \['sample', 'paper_code'\]"):
        LP0AP1Policy.for_cell(cell, ckpt=pick_ckpt, pick_rule="argmax")
    with pytest.raises(ConfigError, match=r"policy.inset_px=-1.0: expected >= 0.0"):
        LP0AP1Policy.for_cell(cell, ckpt=pick_ckpt, pick_rule="paper_code", inset_px=-1.0)
