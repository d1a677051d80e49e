"""The template T of the paper: an overhead image of the fully flattened shirt and its keypoints.

KP moves keypoints to their places on T (fitted to the current shirt), IDYN takes T as its goal
image, and folding metrics compare against a template too. A simulated cell gives T from
its flat view (`PrivilegedCell.flat_view`, which leaves the cell in use undisturbed); a real cell
loads one recorded and labelled once (`FlatTemplate.load`, an `.npz` from `save`).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from collect.cell import PrivilegedCell, perception
from collect.cell.garment import KEYPOINT_CLASSES, KEYPOINT_NAMES


class TemplateError(ValueError):
    """A template file that is missing or malformed, or a cell that cannot give one."""


@dataclass(frozen=True)
class FlatTemplate:
    rgb: np.ndarray  # (H, W, 3) uint8: the flat shirt as the overhead camera sees it
    keypoints_px: np.ndarray  # (5, 2) pixel (u, v) in KEYPOINT_NAMES order
    perception: perception.GarmentPerception  # how that camera sees the garment

    def __post_init__(self):
        rgb, kp = np.asarray(self.rgb), np.asarray(self.keypoints_px, dtype=np.float64)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise TemplateError(f"template rgb: expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
        if kp.shape != (len(KEYPOINT_NAMES), 2) or not np.all(np.isfinite(kp)):
            raise TemplateError(
                f"template keypoints_px: expected {len(KEYPOINT_NAMES)} finite (u, v) "
                f"rows ({', '.join(KEYPOINT_NAMES)}), got shape {kp.shape}"
            )
        object.__setattr__(self, "keypoints_px", kp)
        if self.com is None:
            raise TemplateError("template rgb: no garment pixel in the image (its perception's mask is empty)")

    # derived once (KP asks for them every action); cached_property writes past the frozen __setattr__
    @functools.cached_property
    def mask(self) -> np.ndarray:
        return self.perception.mask(self.rgb)

    @functools.cached_property
    def com(self) -> np.ndarray | None:
        return perception.center_of_mass(self.mask)

    @functools.cached_property
    def keypoint_classes(self) -> np.ndarray:
        return np.array([KEYPOINT_CLASSES[k] for k in KEYPOINT_NAMES], dtype=np.int64)

    def save(self, path) -> None:
        np.savez_compressed(
            Path(path),
            rgb=self.rgb,
            keypoints_px=self.keypoints_px,
            keypoint_names=np.array(KEYPOINT_NAMES),
            perception=np.array(json.dumps(self.perception.to_dict())),
        )

    @classmethod
    def load(cls, path) -> FlatTemplate:
        path = Path(path)
        if not path.is_file():
            raise TemplateError(f"template={path}: no such file (save one with FlatTemplate.save)")
        try:
            with np.load(path, allow_pickle=False) as f:
                names = tuple(str(n) for n in f["keypoint_names"])
                rgb, kp = f["rgb"], f["keypoints_px"]
                seen = perception.GarmentPerception.from_dict(json.loads(str(f["perception"])))
        except (OSError, ValueError, KeyError) as err:
            raise TemplateError(
                f"template={path}: not a template file with rgb, keypoints_px, keypoint_names and perception ({err})"
            ) from err
        if names != KEYPOINT_NAMES:
            raise TemplateError(f"template={path}: keypoint_names {list(names)}, expected {list(KEYPOINT_NAMES)}")
        try:
            return cls(rgb, kp, seen)
        except TemplateError as err:
            raise TemplateError(f"template={path}: {err}") from err

    @classmethod
    def of_cell(cls, cell: PrivilegedCell) -> FlatTemplate:
        """The simulated cell's own flat shirt and its true keypoints (the cell is not disturbed)."""
        obs, state = cell.flat_view()
        return cls(obs.rgb, state.keypoint_pixels, obs.perception)

    @classmethod
    def for_cell(cls, cell, path=None) -> FlatTemplate:
        """The template at `path` if given, else the simulated cell's own."""
        if path is not None:
            return cls.load(path)
        if isinstance(cell, PrivilegedCell):
            return cls.of_cell(cell)
        raise TemplateError(f"{type(cell).__name__}: a real cell needs a recorded template file (policy.template=PATH)")
