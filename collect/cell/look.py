"""Domain randomisation of the simulated cell's look (`cell.look.randomize=true`; docs/garments.md).

Per episode, from a generator spawned off the episode's own (so the crumple and the policy draw
exactly what they draw without it): the garment's base colour and print (solid, two-tone, stripes,
checks), the mat's colour and its checker texture, the lights' brightness and the directional
light's tilt, and a small shift of the camera. `draw_look` gives the values, `SimCell.apply_look`
puts them in the model. A look the cell's colour rule cannot tell apart from the mat (its mask of
the flat garment off from the true one) is redrawn by the cell, from the same generator.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from collect.cell.config import LookConfig

TEXTURE_PX = 64  # side of the garment's and the mat's texture images
STRIPE_PERIOD = 8  # texture pixels per stripe pair (about 5 cm on the default shirt)
CHECK_PERIOD = 16  # texture pixels per check pair
MAT_CHECKS = 12  # checker repeats across the drawn mat (2 x 2 m): squares of about 8 cm


@dataclass(frozen=True)
class Look:
    garment_texture: np.ndarray  # (TEXTURE_PX, TEXTURE_PX, 3) uint8; v runs from the hem (0) to the collar (1)
    mat_texture: np.ndarray  # (TEXTURE_PX, TEXTURE_PX, 3) uint8, one checker tile pair per image
    pattern: str
    garment_rgb: tuple[float, float, float]  # the base colour, [0, 1]
    mat_rgb: tuple[float, float, float]
    light_scale: float
    light_dir: tuple[float, float, float]
    camera_offset: tuple[float, float, float]  # m: x, y and height added to the configured camera

    def describe(self) -> dict:
        return {
            "pattern": self.pattern,
            "garment_rgb": [round(c, 4) for c in self.garment_rgb],
            "mat_rgb": [round(c, 4) for c in self.mat_rgb],
            "light_scale": round(self.light_scale, 4),
            "light_dir": [round(c, 4) for c in self.light_dir],
            "camera_offset_m": [round(c, 4) for c in self.camera_offset],
        }


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h % 1.0, s, v))  # type: ignore[return-value]


def _image(rgb) -> np.ndarray:
    return np.broadcast_to(np.round(255 * np.asarray(rgb, np.float64)).astype(np.uint8), (TEXTURE_PX, TEXTURE_PX, 3))


def garment_texture(pattern: str, a, b) -> np.ndarray:
    """The garment's print from its two colours: row 0 is the hem's end of the texture."""
    img = np.array(_image(a))
    rows, cols = np.mgrid[0:TEXTURE_PX, 0:TEXTURE_PX]
    second = {
        "solid": np.zeros_like(rows, bool),
        "two_tone": rows >= TEXTURE_PX // 2,
        "stripes": (rows % STRIPE_PERIOD) >= STRIPE_PERIOD // 2,
        "checks": ((rows // (CHECK_PERIOD // 2)) + (cols // (CHECK_PERIOD // 2))) % 2 == 1,
    }[pattern]
    img[second] = _image(b)[second]
    return img


def mat_texture(rgb, contrast: float) -> np.ndarray:
    """One 2 x 2 checker tile pair of the mat's colour, the second square `contrast` darker."""
    img = np.array(_image(rgb))
    rows, cols = np.mgrid[0:TEXTURE_PX, 0:TEXTURE_PX]
    dark = ((rows // (TEXTURE_PX // 2)) + (cols // (TEXTURE_PX // 2))) % 2 == 1
    img[dark] = _image(np.asarray(rgb) * (1.0 - contrast))[dark]
    return img


def draw_look(cfg: LookConfig, rng: np.random.Generator, garment_rgb, mat_rgb) -> Look:
    """One episode's look; `garment_rgb` and `mat_rgb` (the configured colours) where it keeps them."""
    base = _hsv(rng.uniform(), rng.uniform(0.45, 0.9), rng.uniform(0.3, 0.75)) if cfg.garment_color else garment_rgb
    pattern = str(cfg.patterns[int(rng.integers(len(cfg.patterns)))])
    h, s, v = colorsys.rgb_to_hsv(*base)
    # the print's second colour: the same hue, much darker or lighter, so both stay far from the mat
    second = _hsv(
        h + rng.uniform(-0.08, 0.08), s, float(np.clip(v + rng.choice([-1, 1]) * rng.uniform(0.2, 0.3), 0.1, 0.9))
    )
    mat = _hsv(rng.uniform(), rng.uniform(0.1, 0.45), rng.uniform(0.7, 0.95)) if cfg.mat_color else mat_rgb
    contrast = float(rng.uniform(0.0, cfg.mat_texture))
    lo, hi = cfg.light_intensity
    scale = float(rng.uniform(lo, hi))
    tilt, azimuth = np.deg2rad(rng.uniform(0.0, cfg.light_tilt)), rng.uniform(0.0, 2 * np.pi)
    direction = (float(np.sin(tilt) * np.cos(azimuth)), float(np.sin(tilt) * np.sin(azimuth)), -float(np.cos(tilt)))
    shift = rng.uniform(-1.0, 1.0, 2) * cfg.camera_shift
    dz = float(rng.uniform(-1.0, 1.0) * cfg.camera_height)
    return Look(
        garment_texture=garment_texture(pattern, base, second),
        mat_texture=mat_texture(mat, contrast),
        pattern=pattern,
        garment_rgb=tuple(float(c) for c in base),  # type: ignore[arg-type]
        mat_rgb=tuple(float(c) for c in mat),  # type: ignore[arg-type]
        light_scale=scale,
        light_dir=direction,
        camera_offset=(float(shift[0]), float(shift[1]), dz),
    )
