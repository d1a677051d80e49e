import dataclasses

import pytest
from hydra.errors import InstantiationException
from hydra.utils import instantiate

from collect.cell.config import (
    ConfigError,
    GarmentConfig,
    PrimitiveConfig,
    SimCellConfig,
)
from collect.compose import compose


@pytest.mark.parametrize(
    "section, field, value, needle",
    [
        ("garment", "mass", -0.1, "garment.mass=-0.1: expected > 0.0"),
        ("garment", "spacing", 0, "garment.spacing=0: expected > 0.005"),
        ("garment", "color", "purple", "garment.color='purple': expected one of"),
        ("garment", "young", float("nan"), "garment.young=nan: expected a finite number"),
        ("camera", "width", 0, "camera.width=0: expected an integer in [16, 4096]"),
        ("physics", "timestep", 0.5, "physics.timestep=0.5: expected <= 0.02"),
        ("physics", "cone", "round", "physics.cone='round': expected 'elliptic' or 'pyramidal'"),
        ("tool", "speed", 0, "tool.speed=0: expected > 0.0"),
    ],
)
def test_invalid_values_name_the_field_and_range(section, field, value, needle):
    with pytest.raises(ConfigError) as err:
        SimCellConfig.from_dict({section: {field: value}})
    assert needle in str(err.value)


def test_unknown_keys_are_errors_not_ignored():
    with pytest.raises(ConfigError, match=r"garment: unknown key\(s\) \['colour'\]"):
        SimCellConfig.from_dict({"garment": {"colour": "red"}})
    with pytest.raises(ConfigError, match=r"cell: unknown key\(s\) \['gripper'\]"):
        SimCellConfig.from_dict({"gripper": {}})


def test_hydra_composes_the_cell_with_overrides():
    cfg = compose(["cell.garment.color=red", "cell.garment.spacing=0.05", "primitives.crumple_drops=2"])
    cell = instantiate(cfg.cell)
    try:
        assert cell.config.garment.color == GarmentConfig(color="red").color
        assert cell.config.garment.spacing == 0.05
        assert cell.model.nflexvert < SimCellConfig().garment.spacing * 1e4  # coarser mesh, fewer vertices
    finally:
        cell.close()
    assert PrimitiveConfig(**cfg.primitives).crumple_drops == 2


def test_hydra_reports_a_bad_value_before_building_the_cell():
    with pytest.raises(InstantiationException, match="garment.mass=-1: expected > 0.0"):
        instantiate(compose(["cell.garment.mass=-1"]).cell)


def _composed_cell(overrides):
    from omegaconf import OmegaConf

    raw = OmegaConf.to_container(compose(overrides).cell, resolve=True)
    raw.pop("_convert_", None)
    return SimCellConfig.from_dict(raw)


def test_the_default_cell_is_the_calibrated_dataclass_defaults_and_sim_fast_the_old_cloth():
    calibrated, fast = _composed_cell([]), _composed_cell(["cell=sim_fast"])
    assert calibrated == SimCellConfig()  # SimCell(), make_cell() and the Gym env get the calibrated cell too
    assert (fast.garment.thickness, fast.physics.mat_friction, fast.physics.mat_priority, fast.physics.cone) == (
        0.0015,
        0.8,
        0,
        "pyramidal",
    )
    assert fast.tool.grasp_strength == 0 < calibrated.tool.grasp_strength  # the fast cell's jaws never slip
    # the calibration changed the cloth and the mat, nothing that moves the camera or sizes the shirt
    assert fast.camera == calibrated.camera and fast.workspace == calibrated.workspace
    assert dataclasses.replace(fast.garment, thickness=calibrated.garment.thickness) == calibrated.garment


def test_a_logged_cell_config_without_a_key_added_since_rebuilds_the_cell_it_was_collected_on():
    from omegaconf import OmegaConf

    from collect.compose import ADDED_CELL_KEYS, logged_cell_config, make_cell

    today = OmegaConf.to_container(compose([]).cell, resolve=True)  # what a run logs: every key
    assert logged_cell_config(today) == today  # nothing missing: nothing changes
    old = {k: dict(v) if isinstance(v, dict) else v for k, v in today.items()}
    for section, key in ADDED_CELL_KEYS:
        del old[section][key]  # a log from before these keys existed
    with make_cell(logged_cell_config(old)) as cell:
        assert (cell.config.tool.grasp_strength, cell.config.tool.grasp_depth) == (0.0, 0.0)  # jaws that never slipped
        assert (cell.config.physics.cone, cell.config.physics.mat_priority) == ("pyramidal", 0)
        assert cell.config.physics.mat_friction == today["physics"]["mat_friction"]  # logged keys are kept
    assert logged_cell_config({"tool": {"speed": 0.5}}) == {"tool": {"speed": 0.5}}  # overrides, not a log
