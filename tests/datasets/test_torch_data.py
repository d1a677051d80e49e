"""PyTorch datasets and the augmentation transform, on a real dataset built from the sim run."""

import math
import re

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from sim_perception import default_perception, garment_mask
from torch.utils.data import DataLoader

from collect.cell import perception
from collect.cell.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES
from datasets import augment as A
from datasets import schema as S
from datasets.build import build
from datasets.torch_data import (
    PAPER_CODE_COVERAGE_SCALE_PX,
    CoverageDynamicsDataset,
    FoldHeatmapDataset,
    InverseDynamicsDataset,
    KeypointHeatmapDataset,
    PickHeatmapDataset,
    as_float,
    collate,
)

SEEDS = range(24)


def observations(root):
    """(episode_id, obs_index, rgb, keypoint px (5, 2), keypoint visible (5,)) of every observation."""
    out = []
    for f in sorted((root / S.TRANSITIONS_DIR).glob("*.parquet")):
        t = pq.read_table(f).to_pylist()
        obs = [(r["step"], r["obs_rgb"], r["obs_keypoints_px"], r["obs_keypoints_visible"]) for r in t]
        obs.append((t[-1]["step"] + 1, t[-1]["next_rgb"], t[-1]["next_keypoints_px"], t[-1]["next_keypoints_visible"]))
        for k, png, kp, vis in obs:
            rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            out.append((t[0]["episode_id"], k, rgb, np.array(kp).reshape(5, 2), np.array(vis, bool)))
    return out


def deepest(mask, x0, y0, side=320):
    """The garment pixel of the crop at (x0, y0) farthest from the background and from the crop's
    edges: a label that no resampling moves off the garment. (u, v, that distance)."""
    crop = np.pad(mask[y0 : y0 + side, x0 : x0 + side].astype(np.uint8), 1)
    d = cv2.distanceTransform(crop, cv2.DIST_L2, 5)[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(d)), d.shape)
    return float(u + x0), float(v + y0), float(d[v, u])


def com_crop(mask):
    """LP0LP1's crop origin: 320 px around the centre of mass, inside the 640x360 image."""
    return tuple(int(c) for c in np.clip(np.round(perception.center_of_mass(mask)) - 160, 0, [640 - 320, 360 - 320]))


def label_table(root):
    return {
        (r["episode_id"], r["obs_index"], r["kind"], r["keypoint_name"]): (
            r["u"],
            r["v"],
            r["u2"],
            r["v2"],
            r["visible"],
        )
        for r in pq.read_table(root / S.LABELS_DIR).to_pylist()
    }


@pytest.fixture(scope="module")
def ds_dir(run_dir, tmp_path_factory):
    """The run as a dataset, with a pick, a fold pair and the true keypoints on every observation."""
    root = tmp_path_factory.mktemp("torchds") / "ds"
    build([run_dir], root, ["test"])
    rows = []
    for eid, k, rgb, kp, vis in observations(root):
        mask = garment_mask(rgb)
        base = dict(episode_id=eid, obs_index=k, source="oracle", labeler="test", round=0, visible=True)
        u, v, depth = deepest(mask, 160, 20)  # pick: inside the centre crop, off every edge
        if depth >= 6:  # RAND may have thrown the shirt out of the centre crop: no pick label then
            rows.append({**base, "kind": "pick", "u": u, "v": v})
        u, v, depth = deepest(mask, *com_crop(mask))  # fold: inside LP0LP1's centre-of-mass crop
        assert depth >= 6, "the shirt has an interior"
        rows.append({**base, "kind": "fold", "u": u, "v": v, "u2": min(u + 60.0, 639.0), "v2": max(v - 30.0, 0.0)})
        for j, name in enumerate(KEYPOINT_NAMES):
            rows.append(
                {
                    **base,
                    "kind": "keypoint",
                    "u": float(np.clip(kp[j, 0], 0, 639)),
                    "v": float(np.clip(kp[j, 1], 0, 359)),
                    "keypoint_class": KEYPOINT_CLASSES[name],
                    "keypoint_name": name,
                    "visible": bool(vis[j]),
                }
            )
    pq.write_table(pa.Table.from_pylist(rows, schema=S.LABELS), root / S.LABELS_DIR / "test.parquet")
    return root


@pytest.fixture(scope="module")
def obs(ds_dir):
    return {(eid, k): (rgb, kp, vis) for eid, k, rgb, kp, vis in observations(ds_dir)}


def image_u8(t: torch.Tensor) -> np.ndarray:
    """A dataset's CHW uint8 RGB as HWC."""
    assert t.dtype == torch.uint8
    return np.ascontiguousarray(t.numpy().transpose(1, 2, 0))


def peak(h: torch.Tensor):
    v, u = np.unravel_index(int(torch.argmax(h)), h.shape)
    return int(u), int(v), float(h[v, u])


# --- the transform -----------------------------------------------------------------------------


def test_flips_and_quarter_turns_are_exact_on_image_and_points():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    pts = rng.integers(0, 32, (20, 2)).astype(float)
    size = (32, 32)
    cases = [(A.flip_lr(size), np.fliplr(img)), (A.flip_ud(size), np.flipud(img))] + [
        (A.rot90(k, size), np.rot90(img, k)) for k in range(4)
    ]
    for m, expected in cases:
        assert np.array_equal(A.warp_image(img, m, size), expected)
        q, inside = A.transform_points(m, pts, size)
        assert inside.all()
        for (u, v), (u2, v2) in zip(pts.astype(int), q):
            assert np.array_equal(img[v, u], expected[int(v2), int(u2)])  # the point still names its pixel
    q, inside = A.transform_points(A.translate(40, 0), pts, size)
    assert not inside.any()  # points that leave the image are flagged


def test_composed_affine_maps_points_with_the_image():
    """A marked pixel of a random image is where the same matrix sends its coordinates, for every preset."""
    rng = np.random.default_rng(1)
    side = 320
    for preset in (A.LP0AP1, A.LP0LP1, A.DYNAMICS):
        for _ in range(20):
            img = np.zeros((side, side), np.float32)
            u, v = rng.uniform(100, 220, 2)
            img = cv2.circle(img, (int(round(u)), int(round(v))), 3, 1.0, -1)
            m = preset.sample(rng, (side, side))
            out = A.warp_image(img, m, (side, side), border=cv2.BORDER_CONSTANT)
            (q,), _ = A.transform_points(m, [(round(u), round(v))], (side, side))
            vs, us = np.nonzero(out > 0.5)
            assert math.hypot(us.mean() - q[0], vs.mean() - q[1]) < 1.0


def test_augmentation_ranges_follow_the_paper():
    rng = np.random.default_rng(2)
    size = (320, 320)
    seen = set()
    for _ in range(300):
        ops = dict(A.LP0AP1.operations(rng, size))
        assert set(ops) == {"flip_lr", "flip_ud", "rot90", "rotate", "affine"}
        lin = ops["affine"][:2, :2]
        assert 0.9 <= lin[0, 0] <= 1.1 and 0.9 <= lin[1, 1] <= 1.1 and lin[0, 1] == lin[1, 0] == 0
        c = np.array([159.5, 159.5])
        shift = ops["affine"][:2, :2] @ c + ops["affine"][:2, 2] - c
        assert np.all(np.abs(shift) <= 0.05 * 320 + 1e-9)
        angle = math.degrees(math.atan2(ops["rotate"][0, 1], ops["rotate"][0, 0]))
        assert -90 <= angle <= 90
        seen.add(tuple(name for name, _ in A.LP0AP1.operations(rng, size)))
    assert len(seen) > 60  # the operations come in random orders (5! = 120 of them)
    ops = A.LP0LP1.operations(rng, size)
    assert {n for n, _ in ops} == {"rot90", "scale_x", "scale_y", "rotate", "translate_x", "translate_y"}


# --- datasets: shapes, dtypes, targets -----------------------------------------------------------


def test_every_dataset_gives_uint8_chw_images_and_float_targets(ds_dir):
    for cls, keys in [
        (PickHeatmapDataset, {"image": (3, 320, 320), "heatmap": (1, 320, 320)}),
        (KeypointHeatmapDataset, {"image": (3, 320, 320), "heatmap": (3, 320, 320)}),
        (FoldHeatmapDataset, {"image": (3, 320, 320), "heatmap": (2, 320, 320)}),
        (InverseDynamicsDataset, {"obs": (3, 360, 360), "next": (3, 360, 360), "action": (4,)}),
        (CoverageDynamicsDataset, {"obs": (3, 360, 360), "action": (4,), "delta": (1,)}),
    ]:
        for augment in (False, True):
            for res in (None, 96):
                ds = cls(ds_dir, augment=augment, seed=3, resolution=res)
                x = ds[len(ds) - 1]
                side = res or keys[next(iter(keys))][-1]
                want = {k: (s if len(s) == 1 else (s[0], side, side)) for k, s in keys.items()}
                assert {k: tuple(v.shape) for k, v in x.items()} == want, cls.__name__
                for k, v in x.items():
                    assert v.dtype == (torch.uint8 if k in ("image", "obs", "next") else torch.float32), (k, v.dtype)
                    if k == "heatmap":
                        assert 0.0 <= float(v.min()) and float(v.max()) <= 1.0
                f = as_float(x)
                assert all(v.dtype == torch.float32 for v in f.values())
                assert all(torch.equal(f[k], x[k].float() / 255) for k in ("image", "obs", "next") if k in x)
    assert len(KeypointHeatmapDataset(ds_dir)) == 10  # 7 transitions in 3 episodes: 10 observations
    assert len(FoldHeatmapDataset(ds_dir, augment=True)) == 10 * A.LP0LP1_COPIES


def test_heatmap_peaks_land_on_the_labels(ds_dir, obs):
    pick = PickHeatmapDataset(ds_dir)
    labels = label_table(ds_dir)
    assert len(pick) >= 6
    for i in range(len(pick)):
        eid, k = pick.key(i)
        u, v = labels[(eid, k, "pick", None)][:2]
        pu, pv, val = peak(pick[i]["heatmap"][0])
        assert (pu + 160, pv + 20) == (u, v) and val == pytest.approx(
            1.0
        )  # the 320 px centre crop: columns 160.., rows 20..
        # sigma 8 px: half the peak at 8 * sqrt(2 ln 2) = 9.42 px from it
        h = pick[i]["heatmap"][0]
        if 10 <= pu < 310:
            assert float(h[pv, pu + 9]) > 0.5 > float(h[pv, pu + 10])
    small = PickHeatmapDataset(ds_dir, resolution=80)
    for i in range(len(small)):
        eid, k = small.key(i)
        u, v = labels[(eid, k, "pick", None)][:2]
        pu, pv, _ = peak(small[i]["heatmap"][0])
        assert abs(pu - ((u - 160 + 0.5) / 4 - 0.5)) <= 0.5 and abs(pv - ((v - 20 + 0.5) / 4 - 0.5)) <= 0.5
    fold = FoldHeatmapDataset(ds_dir)
    for i in range(len(fold)):
        eid, k = fold.key(i)
        u, v, u2, v2, _ = labels[(eid, k, "fold", None)]
        x0, y0 = com_crop(garment_mask(obs[(eid, k)][0]))
        h = fold[i]["heatmap"]
        assert peak(h[0]) == (u - x0, v - y0, 1.0)
        if x0 <= u2 < x0 + 320 and y0 <= v2 < y0 + 320:
            assert peak(h[1])[:2] == (round(u2) - x0, round(v2) - y0)
        else:
            assert float(h[1].max()) < 1.0  # a place outside the crop is dropped (at most its Gaussian's tail shows)
    kp = KeypointHeatmapDataset(ds_dir)
    drawn = 0
    for i in range(len(kp)):
        eid, k = kp.key(i)
        h = kp[i]["heatmap"]
        for name in KEYPOINT_NAMES:
            u, v, _, _, visible = labels[(eid, k, "keypoint", name)]
            x, y = u - 160, v - 20
            inside = -0.5 <= x < 319.5 and -0.5 <= y < 319.5
            val = float(h[KEYPOINT_CLASSES[name], int(round(y)), int(round(x))]) if inside else None
            if visible and inside:
                assert val > 0.99
                drawn += 1
            elif inside and not any(
                labels[(eid, k, "keypoint", n)][4]
                for n in KEYPOINT_NAMES
                if KEYPOINT_CLASSES[n] == KEYPOINT_CLASSES[name]
            ):
                assert val == 0.0  # hidden keypoints are not drawn
    assert drawn > 0


@pytest.mark.parametrize("resolution", [128, 64, 200])
def test_a_smaller_resolution_is_the_resized_crop(ds_dir, obs, resolution):
    """Crop, reduction and resize in one warp equal the crop resized with area averaging (a shift of
    one output pixel would give a mean difference of several grey levels)."""
    ds = PickHeatmapDataset(ds_dir, resolution=resolution)
    for i in range(0, len(ds), 3):
        rgb = obs[ds.key(i)][0]
        ref = cv2.resize(
            np.ascontiguousarray(rgb[20:340, 160:480]), (resolution, resolution), interpolation=cv2.INTER_AREA
        )
        assert np.abs(image_u8(ds[i]["image"]).astype(int) - ref).mean() < 1.0


def test_several_pick_labels_on_one_observation_all_peak(ds_dir, obs):
    (eid, k), (rgb, _, _) = max(obs.items(), key=lambda o: garment_mask(o[1][0])[20:340, 160:480].sum())
    vs, us = np.nonzero(garment_mask(rgb)[20:340, 160:480])
    pts = [(float(us[j] + 160), float(vs[j] + 20)) for j in np.linspace(0, len(us) - 1, 3).astype(int)]
    base = dict(episode_id=eid, obs_index=k, kind="pick", visible=True, source="human", labeler="t", round=1)
    ds = PickHeatmapDataset(ds_dir, labels=[{**base, "u": u, "v": v} for u, v in pts])
    h = ds[0]["heatmap"][0]
    assert len(ds) == 1 and all(float(h[int(v) - 20, int(u) - 160]) == pytest.approx(1.0) for u, v in pts)


@pytest.mark.parametrize("resolution", [None, 128])
def test_augmented_labels_stay_on_their_garment_pixel(ds_dir, obs, resolution):
    """Label on the garment of o_t => the transformed label is on the garment of the transformed o_t."""
    labels = label_table(ds_dir)
    checked = dropped = 0
    for cls, channel in ((PickHeatmapDataset, 0), (FoldHeatmapDataset, 0)):  # LP0AP1's and LP0LP1's augmentations
        for seed in SEEDS:
            ds = cls(ds_dir, augment=True, seed=seed, resolution=resolution)
            copies = A.LP0LP1_COPIES if cls is FoldHeatmapDataset else 1
            for i in range(seed % copies, len(ds), copies):
                x = ds[i]
                eid, k = ds.key(i)
                u, v = labels[(eid, k, "pick" if cls is PickHeatmapDataset else "fold", None)][:2]
                assert garment_mask(obs[(eid, k)][0])[int(v), int(u)]  # on the garment of o_t
                h = x["heatmap"][channel]
                if float(h.max()) < 0.5:  # the label left the image: dropped, not drawn
                    dropped += 1
                    continue
                pu, pv, _ = peak(h)
                assert garment_mask(image_u8(x["image"]))[pv, pu], (cls.__name__, seed, i)
                checked += 1
    assert checked > 300 and dropped < checked / 10


def test_flip_and_rot90_augmentation_is_exact_in_the_dataset(ds_dir):
    plain = PickHeatmapDataset(ds_dir)
    dihedral = [
        lambda a, k=k, f=f: np.rot90(a[:, ::-1] if f else a, k, axes=(-2, -1)) for k in range(4) for f in (False, True)
    ]
    used = set()
    for seed in range(12):
        ds = PickHeatmapDataset(ds_dir, augment=True, seed=seed, augmentation=A.EXACT)
        for i in (0, 5):
            x, ref = ds[i], plain[i]
            img, rimg = x["image"].numpy(), ref["image"].numpy()
            match = [j for j, d in enumerate(dihedral) if np.array_equal(img, d(rimg))]
            assert match, "flips and quarter turns must permute pixels exactly"
            used.update(match)
            np.testing.assert_allclose(x["heatmap"].numpy(), dihedral[match[0]](ref["heatmap"].numpy()), atol=1e-6)
    assert len(used) >= 5


def test_epochs_and_seeds_give_new_but_reproducible_augmentations(ds_dir):
    a, b = PickHeatmapDataset(ds_dir, augment=True, seed=7), PickHeatmapDataset(ds_dir, augment=True, seed=7)
    assert torch.equal(a[2]["image"], b[2]["image"])
    first = a[2]["image"].clone()
    a.set_epoch(1)
    assert not torch.equal(first, a[2]["image"])
    assert not torch.equal(first, PickHeatmapDataset(ds_dir, augment=True, seed=8)[2]["image"])
    fold = FoldHeatmapDataset(ds_dir, augment=True, seed=7)
    assert fold.key(0) == fold.key(A.LP0LP1_COPIES - 1) != fold.key(A.LP0LP1_COPIES)
    assert not torch.equal(fold[0]["image"], fold[1]["image"])  # 20 different copies of one demonstration


def test_fold_crop_is_centred_on_the_centre_of_mass_inside_the_image(ds_dir, obs):
    ds = FoldHeatmapDataset(ds_dir)
    for i in range(len(ds)):
        eid, k = ds.key(i)
        rgb = obs[(eid, k)][0]
        x0, y0 = com_crop(garment_mask(rgb))
        assert np.array_equal(image_u8(ds[i]["image"]), rgb[y0 : y0 + 320, x0 : x0 + 320])


# --- IDYN, CRL -------------------------------------------------------------------------------------


def test_inverse_dynamics_targets_are_the_actions_in_the_crop(ds_dir):
    t = pq.read_table(
        ds_dir / S.TRANSITIONS_DIR, columns=["episode_id", "step", "pick_u", "pick_v", "place_u", "place_v"]
    ).to_pylist()
    acts = {(r["episode_id"], r["step"]): np.array([r["pick_u"], r["pick_v"], r["place_u"], r["place_v"]]) for r in t}
    outside = sum(1 for a in acts.values() if not (np.all(a[::2] >= 139.5) and np.all(a[::2] < 499.5)))
    ds = InverseDynamicsDataset(ds_dir)
    assert ds.stats["skipped_outside_crop"] == outside and len(ds) == len(t) - outside
    small = InverseDynamicsDataset(ds_dir, resolution=90)
    for i in range(len(ds)):
        a = ds[i]["action"].numpy()
        assert np.all((a >= 0) & (a <= 1))
        np.testing.assert_allclose(
            a * 360 - 0.5 + [140, 0, 140, 0], acts[ds.key(i)], atol=1e-3
        )  # columns 140..499 of 640
        np.testing.assert_allclose(small[i]["action"].numpy(), a, atol=1e-6)  # resolution-independent
    x = ds[0]
    assert not torch.equal(x["obs"], x["next"])
    aug = InverseDynamicsDataset(ds_dir, augment=True, seed=1)
    for seed in range(10):
        aug.set_epoch(seed)
        for i in range(len(aug)):
            a = aug[i]["action"].numpy()
            assert np.all((a >= 0) & (a <= 1))
    assert CoverageDynamicsDataset(ds_dir, outside="skip").stats["skipped_outside_crop"] == outside


def test_coverage_dynamics_target_is_the_normalised_coverage_change(ds_dir):
    t = pq.read_table(
        ds_dir / S.TRANSITIONS_DIR, columns=["episode_id", "step", "coverage_before_px", "coverage_after_px"]
    ).to_pylist()
    change = {(r["episode_id"], r["step"]): r["coverage_after_px"] - r["coverage_before_px"] for r in t}
    for augment, scale_px in ((False, None), (True, None), (False, PAPER_CODE_COVERAGE_SCALE_PX)):
        ds = CoverageDynamicsDataset(ds_dir, augment=augment, coverage_scale_px=scale_px)
        assert len(ds) == len(t)  # points outside the crop are clipped, as in the paper's code
        for i in range(len(ds)):
            x = ds[i]
            want = change[ds.key(i)] / (
                scale_px or default_perception().flat_px
            )  # the flat shirt's 47,000 px by default
            assert -1.0 <= float(x["delta"]) <= 1.0 and float(x["delta"]) == pytest.approx(want, abs=1e-6)
            assert float(x["action"].min()) >= 0 and float(x["action"].max()) <= 1


# --- errors, loading -------------------------------------------------------------------------------


def test_missing_labels_fail_at_construction_naming_dir_and_kind(run_dir, ds_dir, tmp_path):
    bare = tmp_path / "bare"
    build([run_dir], bare, ["test"])
    for cls, kind in ((PickHeatmapDataset, "pick"), (KeypointHeatmapDataset, "keypoint"), (FoldHeatmapDataset, "fold")):
        with pytest.raises(S.DatasetError, match=re.escape(f"{bare}: no kind='{kind}' labels")):
            cls(bare)
    only_pick = pa.Table.from_pylist(
        [r for r in pq.read_table(ds_dir / S.LABELS_DIR).to_pylist() if r["kind"] == "pick"], schema=S.LABELS
    )
    pq.write_table(only_pick, bare / S.LABELS_DIR / "picks.parquet")
    assert len(PickHeatmapDataset(bare)) == only_pick.num_rows
    with pytest.raises(S.DatasetError, match="kind='fold'"):
        FoldHeatmapDataset(bare)
    with pytest.raises(S.DatasetError, match="rounds <= -1"):
        PickHeatmapDataset(bare, max_round=-1)
    hidden = [
        {**r, "visible": False} for r in pq.read_table(ds_dir / S.LABELS_DIR).to_pylist() if r["kind"] == "keypoint"
    ]
    with pytest.raises(S.DatasetError, match="none is visible"):
        KeypointHeatmapDataset(bare, labels=hidden)
    with pytest.raises(S.DatasetError, match="does not hold"):
        PickHeatmapDataset(bare, labels=[{**only_pick.to_pylist()[0], "obs_index": 99}])
    with pytest.raises(S.DatasetError, match="not a dataset"):
        PickHeatmapDataset(tmp_path / "nowhere")


def test_workers_decode_and_the_main_process_does_not(ds_dir):
    ds = FoldHeatmapDataset(ds_dir, augment=True, resolution=64)
    batches = list(DataLoader(ds, batch_size=50, num_workers=2, collate_fn=collate))
    assert sum(b["image"].shape[0] for b in batches) == 200 and batches[0]["heatmap"].shape == (50, 2, 64, 64)
    assert not ds._store.cache.items  # no PNG was read (nor decoded) in this process
    main = list(DataLoader(ds, batch_size=50, num_workers=0, collate_fn=collate))
    for b, c in zip(batches, main):
        assert torch.equal(b["image"], c["image"]) and torch.equal(b["heatmap"], c["heatmap"])


def test_a_png_that_does_not_decode_is_named_by_file_episode_and_observation(run_dir, tmp_path):
    root = tmp_path / "ds"
    build([run_dir], root, ["test"])
    clean = InverseDynamicsDataset(root)
    eid, t = clean.key(0)
    file = clean.index.files[eid]
    table = pq.read_table(file)
    k = t + 1  # item 0's o_t+1: a row's obs_rgb, or the last row's next_rgb
    column, row = ("obs_rgb", k) if k < table.num_rows else ("next_rgb", table.num_rows - 1)
    pngs = table[column].to_pylist()
    pngs[row] = b"\x89PNG\r\n\x1a\n not the rest of a PNG"
    pq.write_table(table.set_column(table.schema.get_field_index(column), column, pa.array(pngs)), file)
    ds = InverseDynamicsDataset(root)
    items = {ds.key(i): i for i in range(len(ds))}
    for i in [0] + ([items[(eid, k)]] if (eid, k) in items else []):  # as o_t+1, and as o_t where it is one
        with pytest.raises(S.DatasetError, match=re.escape(f"{file}: observation {k} of episode {eid}: its RGB PNG")):
            ds[i]
