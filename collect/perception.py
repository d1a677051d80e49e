"""Garment perception from the overhead RGB image: the one place every policy and metric uses.

The mask is the paper's colour threshold (a blue garment on a pink mat: blue exceeds red).
"""

from __future__ import annotations

import cv2
import numpy as np

FLAT_COVERAGE_PX = 47_000  # the paper's fully flattened shirt mask
EDGE_BAND_PX = 40  # AEP's erosion depth


def garment_mask(rgb: np.ndarray, margin: int = 20) -> np.ndarray:
    """Boolean (H, W) mask of garment pixels: B > R + margin (the code's B > R, made robust to noise)."""
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected an (H, W, 3) uint8 image, got {rgb.shape} {rgb.dtype}")
    return rgb[..., 2].astype(np.int16) > rgb[..., 0].astype(np.int16) + margin


def coverage_px(mask: np.ndarray) -> int:
    return int(np.count_nonzero(mask))


def coverage(mask: np.ndarray, flat_px: float = FLAT_COVERAGE_PX) -> float:
    """Coverage as a fraction of the flat reference."""
    return coverage_px(mask) / float(flat_px)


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
