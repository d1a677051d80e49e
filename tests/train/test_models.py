"""The paper's networks: shapes, parameter counts, batched CRL scoring, and a task an FCN must learn."""

import numpy as np
import pytest
import torch

from train.lightning_modules import heatmap_peaks
from train.models import CoverageCRL, HeatmapFCN, ModelError, SiameseIDYN, resnet


def test_parameter_counts_match_the_paper():
    count = lambda m: sum(p.numel() for p in m.parameters()) / 1e6  # noqa: E731
    assert count(SiameseIDYN()) == pytest.approx(21.8, abs=0.05)
    assert count(CoverageCRL()) == pytest.approx(22.3, abs=0.05)


def test_heatmap_fcn_outputs_one_map_per_channel_at_input_size():
    for c in (1, 2, 3):
        assert HeatmapFCN(c, "resnet18")(torch.rand(2, 3, 64, 96)).shape == (2, c, 64, 96)


def test_batched_crl_scoring_equals_scoring_each_action_with_its_own_image():
    torch.manual_seed(0)
    model = CoverageCRL("resnet18").eval()
    obs, actions = torch.rand(1, 3, 64, 64), torch.rand(50, 4)
    with torch.no_grad():
        naive = torch.stack([model(obs, a[None])[0] for a in actions])
    fast = model.score_actions(obs, actions, batch=16)
    torch.testing.assert_close(fast, naive, rtol=1e-5, atol=1e-6)


def blobs(n, side, rng):
    """Images with one bright blob at a random place, and its Gaussian target."""
    yy, xx = np.mgrid[0:side, 0:side]
    imgs, maps, centres = [], [], []
    for _ in range(n):
        c = rng.uniform(8, side - 8, 2)
        d2 = (xx - c[0]) ** 2 + (yy - c[1]) ** 2
        img = rng.uniform(0, 0.3, (3, side, side)) + np.exp(-d2 / 8.0)[None] * 0.7
        imgs.append(img)
        maps.append(np.exp(-d2 / (2 * 3.0**2))[None])
        centres.append(c)
    return (
        torch.tensor(np.array(imgs), dtype=torch.float32),
        torch.tensor(np.array(maps), dtype=torch.float32),
        np.array(centres),
    )


def test_fcn_learns_to_locate_a_blob_within_a_few_pixels():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    model = HeatmapFCN(1, "resnet18")
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for _ in range(60):
        x, y, _ = blobs(8, 48, rng)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(model(x), y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    x, _, centres = blobs(32, 48, np.random.default_rng(99))  # unseen placements
    with torch.no_grad():
        peaks = heatmap_peaks(model(x))[:, 0].numpy()
    err = np.linalg.norm(peaks - centres, axis=1)
    # Chance level on a 48x48 image is ~18 px; a learned locator is within a few pixels.
    assert np.median(err) < 3.0 and np.mean(err < 5.0) > 0.8, err


def test_weights_of_the_wrong_shape_are_refused(tmp_path):
    bad = tmp_path / "resnet18.pth"
    torch.save(resnet("resnet18").state_dict(), bad)
    with pytest.raises(ModelError, match=r"pretrained=.*resnet18.pth: not resnet34 ImageNet weights"):
        resnet("resnet34", bad)
    with pytest.raises(ModelError, match="no such weights file"):
        resnet("resnet34", tmp_path / "missing.pth")
    assert resnet("resnet18", bad) is not None  # the right shape loads


def test_the_mean_target_baseline_answers_the_training_mean_per_point():
    from train.lightning_modules import IDYNModule
    from train.run import mean_target_baseline

    module = IDYNModule(SiameseIDYN(backbone="resnet18"), optimizer=torch.optim.SGD, crop_px=100)
    # pick at (0.2, 0.4) and (0.4, 0.4): mean (0.3, 0.4); place always (0.5, 0.5)
    train = [{"action": torch.tensor([[0.2, 0.4, 0.5, 0.5], [0.4, 0.4, 0.5, 0.5]])}]
    val = [{"action": torch.tensor([[0.3, 0.7, 0.5, 0.9]])}]
    r = mean_target_baseline(module, train, val)
    # pick 30 px and place 40 px from the training means, in pixels of the 100 px crop
    assert r["baseline_val_pixel_error_n"] == 2
    assert r["baseline_val_pixel_error_mean"] == pytest.approx(35.0, abs=1e-4)
    assert r["baseline_val_pixel_error_std"] == pytest.approx(5.0, abs=1e-4)


def test_a_pick_heatmap_error_is_the_distance_to_the_nearest_of_its_labels():
    from datasets.torch_data import gaussian_heatmap
    from train.lightning_modules import HeatmapModule
    from train.run import mean_target_baseline

    def target(*channels):  # each channel: its labels' (u, v) in the 64 px map (none: unlabelled)
        maps = [gaussian_heatmap(np.array(labels, np.float64).reshape(-1, 2), 64, 4.0) for labels in channels]
        return {"heatmap": torch.tensor(np.stack(maps))[None]}

    # 64 px maps of a 128 px crop: one map pixel is 2 crop pixels
    module = HeatmapModule(HeatmapFCN(2, "resnet18"), optimizer=torch.optim.SGD, crop_px=128)
    two_labels = target([(10, 10), (50, 40)], [])
    on_second = module.errors(torch.tensor([[[100.0, 80.0], [0.0, 0.0]]]), two_labels)
    assert on_second.shape == (1,) and float(on_second[0]) == pytest.approx(0.0, abs=1e-4)
    near_first = module.errors(torch.tensor([[[24.0, 20.0], [0.0, 0.0]]]), two_labels)
    assert float(near_first[0]) == pytest.approx(4.0, abs=1e-4)  # 2 map px from (10, 10)

    # the mean training pick, (30, 30), is one of the validation target's two labels
    train = [target([(x, 30)], [(x, 30)]) for x in (20, 40)]
    val = [target([(60, 5), (30, 30)], [(60, 5), (30, 30)])]
    r = mean_target_baseline(module, train, val)
    assert r["baseline_val_pixel_error_n"] == 2 and r["baseline_val_pixel_error_mean"] == pytest.approx(0.0, abs=1e-4)
