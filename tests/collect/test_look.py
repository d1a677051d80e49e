"""Domain randomisation of the simulated cell's look (cell.look): off by default, seeded per episode,
leaving the physics and the episode's own draws alone, and always a look the colour rule can see."""

import functools
import hashlib
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from collect.cell.config import ConfigError, LookConfig
from collect.cell.look import Look
from collect.cell.sim import SimCell
from collect.compose import logged_cell_config


@functools.cache
def _fast(randomize: bool) -> dict:
    from omegaconf import OmegaConf

    from collect.compose import compose

    raw = OmegaConf.to_container(compose(["cell=sim_fast", f"cell.look.randomize={str(randomize).lower()}"]).cell)
    return {k: v for k, v in raw.items() if not k.startswith("_")}


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


CRUMPLE = {"crumple_drops": 1}


def test_off_by_default_the_model_has_no_textures_and_the_look_is_as_configured():
    assert LookConfig().randomize is False
    with SimCell(_fast(False)) as cell:
        assert cell.model.ntex == 0 and "<asset>" not in cell._mjcf()
        cell.reset("crumpled", np.random.default_rng([3, 0, 0]), CRUMPLE)
        assert cell.look is None
        with pytest.raises(ValueError, match=r"built without cell.look.randomize=true"):
            cell.apply_look(None)


def test_a_look_is_drawn_from_the_episode_seed_and_leaves_its_crumple_alone():
    with SimCell(_fast(True)) as cell, SimCell(_fast(False)) as plain:
        looks, images = [], []
        for seed in (0, 1, 0):
            cell.reset("crumpled", np.random.default_rng([3, 0, seed]), CRUMPLE)
            looks.append(cell.look.describe())
            images.append(_digest(cell.observe().rgb))
            plain.reset("crumpled", np.random.default_rng([3, 0, seed]), CRUMPLE)
            # the look comes from a child generator: the crumple draws what it draws without one
            assert np.array_equal(cell.vertices, plain.vertices)
        assert looks[0] == looks[2] and images[0] == images[2]  # same seed, same look, same pixels
        assert looks[0] != looks[1] and images[0] != images[1]


def test_every_look_drawn_is_one_the_colour_rule_sees_and_the_camera_moves_with_it():
    seen_patterns = set()
    with SimCell(_fast(True)) as cell:
        for seed in range(10):
            cell.reset("flat", None)  # no generator: the look of the episode before stays
            look = cell.randomize_look(np.random.default_rng([7, seed]))
            assert isinstance(look, Look)
            seen_patterns.add(look.pattern)
            obs, _ = cell.flat_view()
            truth = cell.true_coverage_mask(cell._flat_data().flexvert_xpos)
            assert (obs.mask & truth).sum() / (obs.mask | truth).sum() >= 0.97
            assert abs(obs.coverage - 1.0) < 0.02
            dx, dy, dz = look.camera_offset
            assert np.allclose(obs.camera.world_from_camera[:3, 3], [dx, dy, cell.config.camera.distance + dz])
            assert max(abs(dx), abs(dy), abs(dz)) <= 0.01
    assert seen_patterns == set(LookConfig.PATTERNS)


def test_a_look_can_keep_the_configured_colours():
    raw = {k: dict(v) for k, v in _fast(True).items()}
    raw["look"].update(garment_color=False, mat_color=False, patterns=["solid"], mat_texture=0.0)
    with SimCell(raw) as cell:
        look = cell.randomize_look(np.random.default_rng(0))
        assert look.pattern == "solid"
        assert np.allclose(look.garment_rgb, cell.config.garment.color)
        assert np.allclose(look.mat_rgb, cell.config.physics.mat_color)


@pytest.mark.parametrize(
    "kw, needle",
    [
        ({"patterns": ["polka"]}, r"look.patterns=\['polka'\]: expected a non-empty list"),
        ({"patterns": []}, r"look.patterns=\[\]"),
        ({"light_intensity": [1.5, 0.5]}, r"look.light_intensity=\[1.5, 0.5\]: expected 0.2 <= lo <= hi <= 2.0"),
        ({"camera_shift": 0.2}, r"look.camera_shift=0.2: expected <= 0.05"),
        ({"randomize": "yes"}, r"look.randomize='yes': expected true or false"),
    ],
)
def test_bad_look_settings_are_refused(kw, needle):
    with pytest.raises(ConfigError, match=needle):
        LookConfig(**kw)


def test_a_log_from_before_looks_rebuilds_the_cell_it_had():
    logged = {k: dict(v) for k, v in _fast(False).items() if k != "look"}
    cfg = logged_cell_config(logged)
    assert cfg["look"] == {}
    with SimCell(cfg) as cell:
        assert cell.config.look.randomize is False
