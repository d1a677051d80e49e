"""The paper's action primitives (appendix "Action Primitive Details"), written once on `Cell`.

Each is a sequence of observe / move_tool / close / open / stow calls, so it runs unchanged on the
simulated and on a real cell. Pick and place points are pixels, deprojected through the depth
camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from collect.cell import perception
from collect.cell.config import PrimitiveConfig

if TYPE_CHECKING:  # annotations only: Cell.reset runs the crumple primitive, so collect.cell imports this module
    from collect.cell import Cell, Observation

# The primitive registry. Append-only: a primitive's index is its code in the Gym env's action
# space and in exported datasets (LeRobot's `action` column), so existing indices never change.
PRIMITIVES = ("flatten", "fold", "drop", "recenter", "recover")


def primitive_index(name: str) -> int:
    if name not in PRIMITIVES:
        raise ValueError(f"primitive={name!r}: unknown; expected one of {list(PRIMITIVES)}")
    return PRIMITIVES.index(name)


@dataclass
class PrimitiveResult:
    primitive: str
    pick_px: np.ndarray | None = None
    place_px: np.ndarray | None = None
    pick_world: np.ndarray | None = None
    place_world: np.ndarray | None = None
    grasped: int = 0  # what the gripper held (sim: cloth vertices); 0 = the pick missed
    info: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        def lst(a):
            return None if a is None else [float(x) for x in a]

        return {
            "primitive": self.primitive,
            "pick_px": lst(self.pick_px),
            "place_px": lst(self.place_px),
            "pick_world": lst(self.pick_world),
            "place_world": lst(self.place_world),
            "grasped": int(self.grasped),
            **self.info,
        }


def _approach(cell: Cell, cfg: PrimitiveConfig) -> None:
    c = cell.workspace_center
    cell.move_tool((c[0], c[1], cfg.approach_height))


def _finish(cell: Cell) -> None:
    cell.stow()
    cell.settle()


def pick_and_place(
    cell: Cell,
    obs: Observation,
    pick_px,
    place_px,
    *,
    fold: bool = False,
    cfg: PrimitiveConfig = PrimitiveConfig(),
) -> PrimitiveResult:
    """Flattening (default) or folding pick-and-place from pixel `pick_px` to pixel `place_px`."""
    cam = obs.camera
    p0 = cam.check_pixel(pick_px, "pick_px")
    p1 = cam.check_pixel(place_px, "place_px")
    x1 = cam.deproject(p0, obs.depth)  # top layer of the fabric at p0
    x2 = cam.deproject(p1, obs.depth)
    _approach(cell, cfg)
    cell.move_tool((x1[0], x1[1], cfg.approach_height))
    # Folding goes deeper, possibly through several layers: at most fold_depth below the surface,
    # never below the mat.
    grasp_z = max(x1[2] - cfg.fold_depth, 0.0) if fold else x1[2]
    cell.move_tool((x1[0], x1[1], grasp_z))
    grasped = cell.close_gripper(layer_depth=x1[2] - grasp_z + 1e-3) if fold else cell.close_gripper()
    lift_z = grasp_z + cfg.lift_height
    cell.move_tool((x1[0], x1[1], lift_z))
    if fold:
        cell.move_tool((x2[0], x2[1], lift_z), speed=cell.nominal_speed * cfg.fold_speed_factor)
        cell.move_tool((x2[0], x2[1], x1[2]))  # lowered before release
        cell.open_gripper()
        cell.move_tool((x2[0], x2[1], x1[2] + cfg.lift_height))
    else:
        cell.move_tool((x2[0], x2[1], lift_z))
        cell.open_gripper()
    _finish(cell)
    return PrimitiveResult("fold" if fold else "flatten", p0, p1, x1, x2, grasped)


def com_drop(cell: Cell, obs: Observation, *, cfg: PrimitiveConfig = PrimitiveConfig()) -> PrimitiveResult:
    """Grasp at the visual centre of mass, raise to drop_height above the workspace centre, let go."""
    mask = obs.mask
    com = perception.center_of_mass(mask)
    if com is None:
        return PrimitiveResult("drop", info={"skipped": "no garment in view"})
    p0 = perception.nearest_garment(mask, com)  # the COM of a bent shape may lie off the cloth
    x1 = obs.camera.deproject(p0, obs.depth)
    c = cell.workspace_center
    _approach(cell, cfg)
    cell.move_tool((x1[0], x1[1], cfg.approach_height))
    cell.move_tool(x1)
    grasped = cell.close_gripper()
    top = np.array([c[0], c[1], cfg.drop_height])
    cell.move_tool(top)
    cell.open_gripper()
    _finish(cell)
    return PrimitiveResult("drop", p0, None, x1, top, grasped)


def crumple(cell: Cell, rng: np.random.Generator, *, cfg: PrimitiveConfig = PrimitiveConfig()) -> list[int]:
    """The reset: `crumple_drops` times grab at the mat near the centre, lift to drop_height, release.

    Returns what each grab held (0 where the random point missed the shirt).
    """
    c = cell.workspace_center
    held = []
    for _ in range(cfg.crumple_drops):
        _approach(cell, cfg)
        off = rng.uniform(-cfg.crumple_offset, cfg.crumple_offset, size=2)
        cell.move_tool((c[0] + off[0], c[1] + off[1], cfg.approach_height))
        cell.move_tool((c[0] + off[0], c[1] + off[1], 0.0))  # at the height of the worksurface
        held.append(cell.close_gripper(layer_depth=cfg.drop_height))  # everything under the jaws
        cell.move_tool((c[0], c[1], cfg.drop_height))
        cell.open_gripper()
        cell.settle()
    _finish(cell)
    return held


def recenter(
    cell: Cell, obs: Observation, rng: np.random.Generator, *, cfg: PrimitiveConfig = PrimitiveConfig()
) -> PrimitiveResult:
    """Pick the garment near the workspace centre (+- noise) and move it by the centre of mass's
    offset from the centre, as the paper's code does. (Its text places the pick at the centre: with
    the centre on the shirt that pick is already there, the shirt does not move, and the
    recentering repeats action after action.)"""
    mask = obs.mask
    center_px = obs.camera.project((*cell.workspace_center, 0.0))
    if not mask.any():
        return PrimitiveResult("recenter", info={"skipped": "no garment in view"})
    p0 = perception.into_garment(mask, center_px, cfg.recenter_inset_px)
    p0 = _clip(
        perception.into_garment(
            mask, p0 + rng.uniform(-cfg.recenter_noise_px, cfg.recenter_noise_px, size=2), cfg.recenter_inset_px
        ),
        obs,
    )
    p1 = _clip(p0 + (center_px - perception.center_of_mass(mask)), obs)
    result = pick_and_place(cell, obs, p0, p1, cfg=cfg)
    result.primitive = "recenter"
    return result


def random_recovery(
    cell: Cell, obs: Observation, rng: np.random.Generator, *, k: float = 23.0, cfg: PrimitiveConfig = PrimitiveConfig()
) -> PrimitiveResult:
    """A random pick on the garment, placed by the analytic edge pull."""
    mask = obs.mask
    p0 = perception.sample_pixel(mask, rng)
    if p0 is None:
        return PrimitiveResult("recover", info={"skipped": "no garment in view"})
    p1 = _clip(perception.edge_pull_place(mask, p0, k), obs)
    result = pick_and_place(cell, obs, p0, p1, cfg=cfg)
    result.primitive = "recover"
    return result


def _clip(p, obs: Observation) -> np.ndarray:
    return np.clip(np.asarray(p, dtype=np.float64), [0, 0], [obs.camera.width - 1, obs.camera.height - 1])


def run_primitive(
    cell: Cell,
    obs: Observation,
    name: str,
    pick_px=None,
    place_px=None,
    rng: np.random.Generator | None = None,
    *,
    cfg: PrimitiveConfig = PrimitiveConfig(),
) -> PrimitiveResult:
    """Dispatch by name: the primitive-level action space shared by the Gym env and the policies."""
    if name in ("flatten", "fold"):
        if pick_px is None or place_px is None:
            raise ValueError(f"primitive {name!r}: needs pick_px and place_px")
        return pick_and_place(cell, obs, pick_px, place_px, fold=name == "fold", cfg=cfg)
    if name == "drop":
        return com_drop(cell, obs, cfg=cfg)
    if name in ("recenter", "recover"):
        if rng is None:
            raise ValueError(f"primitive {name!r}: needs a random generator (rng)")
        return (recenter if name == "recenter" else random_recovery)(cell, obs, rng, cfg=cfg)
    raise ValueError(f"primitive={name!r}: unknown; expected one of {list(PRIMITIVES)}")
