"""Garment perception from the overhead RGB image: the one place every policy and metric uses.

The mask is the paper's colour threshold (its code: blue exceeds red, for a blue shirt on a pink
mat), generalised to any garment and mat colour: a pixel is garment when, along the line from the
mat's colour to the garment's as the camera renders them, it lies nearer the garment's. Coverage
is in pixels, and as a fraction of the flat shirt's mask measured on the same cell (the paper's
47,000 px on its cell), so a colour or camera change keeps the flat shirt at 100 %.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

EDGE_BAND_PX = 40  # AEP's erosion depth
FLAT_THRESHOLD = 0.96  # the paper's C: 45,000 of its 47,000 px flat mask


def _colour(name: str, value) -> tuple[float, float, float]:
    c = tuple(float(x) for x in np.asarray(value, np.float64).ravel())
    if len(c) != 3 or not all(np.isfinite(x) and 0.0 <= x <= 255.0 for x in c):
        raise ValueError(f"perception.{name}={value!r}: expected an (r, g, b) colour in [0, 255]")
    return c  # type: ignore[return-value]


@dataclass(frozen=True)
class GarmentPerception:
    """How a cell's camera sees its garment: the rendered garment and mat colours (0-255 RGB) and
    the flat shirt's mask area in pixels. Cells give one (`Cell.perception`); a recorded one loads
    with `from_dict`."""

    garment_rgb: tuple[float, float, float]
    background_rgb: tuple[float, float, float]
    flat_px: float

    def __post_init__(self):
        g, b = _colour("garment_rgb", self.garment_rgb), _colour("background_rgb", self.background_rgb)
        object.__setattr__(self, "garment_rgb", g)
        object.__setattr__(self, "background_rgb", b)
        d = np.subtract(g, b)
        if float(np.linalg.norm(d)) < 30.0:
            raise ValueError(
                f"perception: garment colour {g} and mat colour {b} are too alike to tell apart (distance < 30)"
            )
        if not (np.isfinite(self.flat_px) and self.flat_px > 0):
            raise ValueError(f"perception.flat_px={self.flat_px!r}: expected a positive pixel count")
        object.__setattr__(self, "flat_px", float(self.flat_px))

    @classmethod
    def measure(cls, rgb: np.ndarray, garment: np.ndarray) -> GarmentPerception:
        """From an image of the flat shirt and its true garment pixels (a simulator knows them): the
        mean colours inside and outside, and the flat area as this rule then measures it."""
        _check_rgb(rgb)
        inside, outside = (
            rgb[garment],
            rgb[~cv2.dilate(garment.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)],
        )
        if len(inside) == 0 or len(outside) == 0:
            raise ValueError("perception: the flat image needs both garment and mat pixels")
        rule = cls(inside.mean(0), outside.mean(0), 1.0)
        return cls(rule.garment_rgb, rule.background_rgb, coverage_px(rule.mask(rgb)))

    def mask(self, rgb: np.ndarray) -> np.ndarray:
        """Boolean (H, W) mask of garment pixels."""
        _check_rgb(rgb)
        g, b = np.asarray(self.garment_rgb), np.asarray(self.background_rgb)
        d = g - b
        return (rgb.astype(np.float32) @ d.astype(np.float32)) > np.float32(d @ (g + b) / 2)

    def coverage(self, mask: np.ndarray) -> float:
        """Coverage of a mask as a fraction of the flat shirt's."""
        return coverage_px(mask) / self.flat_px

    def to_dict(self) -> dict[str, Any]:
        return {
            "garment_rgb": list(self.garment_rgb),
            "background_rgb": list(self.background_rgb),
            "flat_px": self.flat_px,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GarmentPerception:
        try:
            return cls(d["garment_rgb"], d["background_rgb"], d["flat_px"])
        except (KeyError, TypeError) as err:
            raise ValueError(f"perception {d!r}: expected garment_rgb, background_rgb and flat_px ({err})") from None


def _check_rgb(rgb: np.ndarray) -> None:
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")


def coverage_px(mask: np.ndarray) -> int:
    return int(np.count_nonzero(mask))


def center_of_mass(mask: np.ndarray) -> np.ndarray | None:
    """Visual centre of mass (u, v) of the mask, or None for an empty mask."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        return None
    return np.array([us.mean(), vs.mean()])


def edge_band(mask: np.ndarray, width_px: int = EDGE_BAND_PX) -> np.ndarray:
    """xor(mask, erode(mask)): the garment pixels within `width_px` of its boundary."""
    m = mask.astype(np.uint8)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * width_px + 1, 2 * width_px + 1))
    # Pad with background so the image border counts as an edge of the garment.
    eroded = cv2.erode(m, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (m ^ eroded).astype(bool)


def nearest_background(mask: np.ndarray, point) -> np.ndarray:
    """The background (non-garment) pixel closest to `point` (u, v)."""
    vs, us = np.nonzero(~mask)
    if len(us) == 0:
        raise ValueError("mask: the garment covers the whole image; no background pixel")
    d2 = (us - point[0]) ** 2 + (vs - point[1]) ** 2
    i = int(np.argmin(d2))
    return np.array([us[i], vs[i]], dtype=np.float64)


def nearest_garment(mask: np.ndarray, point) -> np.ndarray:
    """The garment pixel closest to `point` (u, v): how model picks that miss are corrected."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        raise ValueError("mask: empty; no garment pixel")
    d2 = (us - point[0]) ** 2 + (vs - point[1]) ** 2
    i = int(np.argmin(d2))
    return np.array([us[i], vs[i]], dtype=np.float64)


def into_garment(mask: np.ndarray, point, inset: float) -> np.ndarray:
    """`point` (u, v) if it lies on the garment; else the nearest garment pixel moved `inset` px
    further in, along the way from `point` to it (kept on the edge where the garment is thinner),
    so that a pick aimed from outside lands inside the edge and not on its last pixel. An empty
    mask leaves `point` as it is."""
    p = np.asarray(point, dtype=np.float64)
    if _on(mask, p) or not mask.any():
        return p
    g = nearest_garment(mask, p)
    inside = g + inset * _unit(g - p)
    return inside if _on(mask, inside) else g


def _on(mask: np.ndarray, p: np.ndarray) -> bool:
    u, v = int(round(p[0])), int(round(p[1]))
    return 0 <= v < mask.shape[0] and 0 <= u < mask.shape[1] and bool(mask[v, u])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else np.zeros_like(v)


def edge_pull_place(mask: np.ndarray, pick, k1: float, k2: float | None = None) -> np.ndarray:
    """AEP's analytic place: p1 = p0 + k1 (p0 - com) + k2 (bgd(p0) - p0), on unit directions.

    The paper's k1 = k2 = 23 are pixel gains; taken on raw offsets (tens of pixels) they would throw
    the place point hundreds of pixels off the image, so both offsets are normalised first.
    """
    k2 = k1 if k2 is None else k2
    p0 = np.asarray(pick, dtype=np.float64)
    com = center_of_mass(mask)
    if com is None:
        raise ValueError("mask: empty; edge pull needs a garment")
    return p0 + k1 * _unit(p0 - com) + k2 * _unit(nearest_background(mask, p0) - p0)


def sample_pixel(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
    """A pixel (u, v) drawn uniformly from the mask, or None if it is empty."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        return None
    i = rng.integers(len(us))
    return np.array([us[i], vs[i]], dtype=np.float64)


def rigid_matrix(theta_deg: float, about, to) -> np.ndarray:
    """The 2x3 pixel transform that rotates by `theta_deg` (counter-clockwise on the image) about
    `about` and then moves `about` to `to`: how a template is laid over an observed garment."""
    m = cv2.getRotationMatrix2D((float(about[0]), float(about[1])), float(theta_deg), 1.0)
    m[:, 2] += np.asarray(to, np.float64) - np.asarray(about, np.float64)
    return m


def transform_pixels(m: np.ndarray, points) -> np.ndarray:
    p = np.asarray(points, np.float64).reshape(-1, 2)
    return p @ m[:, :2].T + m[:, 2]


def warp_mask(mask: np.ndarray, m: np.ndarray, shape=None) -> np.ndarray:
    h, w = (shape or mask.shape)[:2]
    return cv2.warpAffine(mask.astype(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST, borderValue=0).astype(bool)


def match_rotation(observed: np.ndarray, template: np.ndarray, step_deg: float = 1.0) -> tuple[float, np.ndarray, int]:
    """ASM's shape match: the rotation theta (a sweep at `step_deg`) of the template mask about its
    centre of mass, moved onto the observed mask's centre of mass, that maximises their overlap
    sum(and(observed, R_theta T + (com(o) - com(T)))). Returns theta (degrees), the 2x3 transform
    (template pixel -> observed pixel) and the overlap in pixels."""
    co, ct = center_of_mass(observed), center_of_mass(template)
    if co is None or ct is None:
        raise ValueError("match_rotation: an empty mask; nothing to match")
    best = (0.0, rigid_matrix(0.0, ct, co), -1)
    for theta in np.arange(0.0, 360.0, step_deg):
        m = rigid_matrix(theta, ct, co)
        overlap = int(np.count_nonzero(observed & warp_mask(template, m, observed.shape)))
        if overlap > best[2]:
            best = (float(theta), m, overlap)
    return best
