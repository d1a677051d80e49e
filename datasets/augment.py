"""The paper's training augmentations as one geometric transform, applied alike to image and points.

Every augmentation here is a planar affine map. A sample's whole pipeline — crop out of the
640x360 observation, the random flips / rotations / scales / translations in their random order,
and the resize to the training resolution — is composed into ONE 3x3 matrix `M` (homogeneous,
source pixel -> output pixel). The image is warped once with it (`cv2.warpAffine`, straight from
the full observation, so a rotated crop shows real mat rather than padding where the observation
has it), and every point label or action point is mapped with the same `M`. Nothing is ever
transformed twice or by a different rule, which is what keeps labels on their garment pixel.

Pixel convention (OpenCV's): integer coordinates are pixel centres; an image of width W spans
[-0.5, W - 0.5). A horizontal flip is x -> W - 1 - x, a quarter turn of an S x S image is
(x, y) -> (y, S - 1 - x) (`np.rot90`'s direction). These are built from exact integer matrices,
so flips and quarter turns are pixel-exact (warping samples at integer positions).

Presets (the appendix's lists, each "applied in a random order"):
  LP0AP1  flip left/right p=0.5, flip up/down p=0.5, rotate k*90 (k ~ U{0..3}), rotate U(-90, 90) deg,
          affine: x and y scales U(0.9, 1.1), translation U(-5 %, 5 %) of the side in x and y.
          KP uses the same ("the same FCN ... with the same hyperparameters").
  LP0LP1  rotate k*90, x scale U(0.95, 1.05), y scale U(0.95, 1.05), rotate U(-45, 45) deg,
          translate x U(-5 %, 5 %), translate y U(-5 %, 5 %); the dataset is expanded x20 with it.
  DYNAMICS the paper lists none for IDYN / CRL; this is the geometric part of its public code's
          set: rotate U(-2, 2) deg, x/y scales U(0.98, 1.02), translation U(-2 %, 2 %).
All rotations and scales are about the centre of the output image; translations are fractions of
the output side, as imgaug's `translate_percent` that the paper's code uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

LP0LP1_COPIES = 20  # "we augment the dataset by a factor of 20"


# --- elementary maps (3x3 homogeneous, pixel-centre coordinates) -------------------------------


def identity() -> np.ndarray:
    return np.eye(3)


def translate(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def _about(linear: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """The 2x2 `linear` map applied about the centre of a (width, height) image."""
    cx, cy = (size[0] - 1) / 2.0, (size[1] - 1) / 2.0
    m = np.eye(3)
    m[:2, :2] = linear
    return translate(cx, cy) @ m @ translate(-cx, -cy)


def flip_lr(size: tuple[int, int]) -> np.ndarray:
    """x -> W - 1 - x."""
    return np.array([[-1.0, 0.0, size[0] - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def flip_ud(size: tuple[int, int]) -> np.ndarray:
    """y -> H - 1 - y."""
    return np.array([[1.0, 0.0, 0.0], [0.0, -1.0, size[1] - 1.0], [0.0, 0.0, 1.0]])


def rot90(k: int, size: tuple[int, int]) -> np.ndarray:
    """k quarter turns as `np.rot90(image, k)` (counter-clockwise on screen); square images only."""
    if size[0] != size[1] and k % 2:
        raise ValueError(f"rot90: an odd number of quarter turns needs a square image, got {size[0]}x{size[1]}")
    s = size[0] - 1.0
    one = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, s], [0.0, 0.0, 1.0]])  # (x, y) -> (y, S-1-x)
    return np.linalg.matrix_power(one, k % 4)


def rotate(degrees: float, size: tuple[int, int]) -> np.ndarray:
    """Rotation by `degrees` about the image centre, counter-clockwise on screen (cv2's sign)."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return _about(np.array([[c, s], [-s, c]]), size)  # y points down: this turns counter-clockwise as seen


def scale(sx: float, sy: float, size: tuple[int, int]) -> np.ndarray:
    """Scale x by sx and y by sy about the image centre."""
    return _about(np.diag([sx, sy]), size)


def crop(x0: float, y0: float) -> np.ndarray:
    """Crop with top-left pixel (x0, y0): source pixel (x0, y0) becomes output pixel (0, 0)."""
    return translate(-x0, -y0)


def resize(factor_x: float, factor_y: float) -> np.ndarray:
    """Resize by these factors (area-consistent: pixel edges map to pixel edges, as cv2.resize)."""
    return np.array([[factor_x, 0.0, 0.5 * factor_x - 0.5], [0.0, factor_y, 0.5 * factor_y - 0.5], [0.0, 0.0, 1.0]])


def center_crop_origin(width: int, height: int, side: int) -> tuple[int, int]:
    """Top-left (x0, y0) of the `side` x `side` centre crop of a width x height image."""
    if side > width or side > height:
        raise ValueError(f"crop {side}x{side} does not fit the {width}x{height} image")
    return (width - side) // 2, (height - side) // 2


# --- applying one transform -------------------------------------------------------------------


def transform_points(m: np.ndarray, points, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) as (u, v) mapped by `m`, and whether each lands inside the (width, height) output."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    q = p @ m[:2, :2].T + m[:2, 2]
    inside = (q[:, 0] >= -0.5) & (q[:, 0] < size[0] - 0.5) & (q[:, 1] >= -0.5) & (q[:, 1] < size[1] - 0.5)
    return q, inside


def warp_image(
    image: np.ndarray,
    m: np.ndarray,
    size: tuple[int, int],
    interpolation: int = cv2.INTER_LINEAR,
    border: int = cv2.BORDER_REPLICATE,
) -> np.ndarray:
    """`image` warped by `m` into a (width, height) output.

    When `m` shrinks the image by 2x or more (a small training resolution), the part of the source
    the output sees is first reduced by the integer factor n = floor(1 / shrink) with area
    averaging (anti-aliasing that bilinear sampling cannot give; integer factors are OpenCV's fast
    path) and `m` adjusted to match, so the points mapped by `m` still land on the same content.
    """
    shrink = math.sqrt(abs(float(np.linalg.det(m[:2, :2]))))
    n = int(1.0 / shrink) if shrink > 0 else 1
    if n >= 2:
        h, w = image.shape[:2]
        inv = np.linalg.inv(m)
        corners = (
            np.array(
                [[-0.5, -0.5, 1], [size[0] - 0.5, -0.5, 1], [-0.5, size[1] - 0.5, 1], [size[0] - 0.5, size[1] - 0.5, 1]]
            )
            @ inv[:2].T
        )
        # The part starts on the n-pixel grid through the source pixel at the output's first edge, so
        # that a plain crop-and-shrink averages exactly the blocks that make each output pixel; two
        # blocks of margin keep every bilinear tap inside the part.
        lo, hi = corners.min(0), corners.max(0)
        x0, y0 = (int(round(c + 0.5)) - 2 * n for c in lo)
        x0, y0 = x0 + n * max(0, -(x0 // n)), y0 + n * max(0, -(y0 // n))  # inside the image, still on the grid
        x1, y1 = min(w, int(math.ceil(hi[0])) + 2 * n), min(h, int(math.ceil(hi[1])) + 2 * n)
        ww, hh = (x1 - x0) // n * n, (y1 - y0) // n * n
        if ww >= n and hh >= n:
            part = cv2.resize(image[y0 : y0 + hh, x0 : x0 + ww], (ww // n, hh // n), interpolation=cv2.INTER_AREA)
            image, m = part, m @ np.linalg.inv(resize(1.0 / n, 1.0 / n) @ crop(x0, y0))
    # BORDER_REPLICATE is imgaug's mode='edge' that the paper's code uses: the mat continues.
    return cv2.warpAffine(image, m[:2], size, flags=interpolation, borderMode=border)


# --- the paper's random augmentations ---------------------------------------------------------


@dataclass(frozen=True)
class Augmentation:
    """A distribution over geometric transforms; `sample` draws one as a 3x3 matrix about the output."""

    name: str
    flip_lr_p: float = 0.0
    flip_ud_p: float = 0.0
    rot90: bool = False
    rotate_deg: float = 0.0  # U(-r, r)
    scale_x: tuple[float, float] = (1.0, 1.0)
    scale_y: tuple[float, float] = (1.0, 1.0)
    translate_frac: float = 0.0  # U(-t, t) of the side, x and y
    affine_as_one: bool = True  # LP0AP1's item 5 is one imgaug Affine (scale then translate); LP0LP1 lists them apart
    random_order: bool = True

    def operations(self, rng: np.random.Generator, size: tuple[int, int]) -> list[tuple[str, np.ndarray]]:
        """The sampled operations, in the sampled order, each (name, matrix)."""
        ops: list[tuple[str, np.ndarray]] = []
        if self.flip_lr_p > 0:
            ops.append(("flip_lr", flip_lr(size) if rng.random() < self.flip_lr_p else identity()))
        if self.flip_ud_p > 0:
            ops.append(("flip_ud", flip_ud(size) if rng.random() < self.flip_ud_p else identity()))
        if self.rot90:
            ops.append(("rot90", rot90(int(rng.integers(4)), size)))
        if self.rotate_deg > 0:
            ops.append(("rotate", rotate(float(rng.uniform(-self.rotate_deg, self.rotate_deg)), size)))
        sx, sy = float(rng.uniform(*self.scale_x)), float(rng.uniform(*self.scale_y))
        t = self.translate_frac
        tx, ty = (float(rng.uniform(-t, t)) * size[0], float(rng.uniform(-t, t)) * size[1]) if t > 0 else (0.0, 0.0)
        if self.affine_as_one:
            if self.scale_x != (1.0, 1.0) or self.scale_y != (1.0, 1.0) or t > 0:
                ops.append(("affine", translate(tx, ty) @ scale(sx, sy, size)))
        else:
            if self.scale_x != (1.0, 1.0):
                ops.append(("scale_x", scale(sx, 1.0, size)))
            if self.scale_y != (1.0, 1.0):
                ops.append(("scale_y", scale(1.0, sy, size)))
            if t > 0:
                ops.append(("translate_x", translate(tx, 0.0)))
                ops.append(("translate_y", translate(0.0, ty)))
        if self.random_order:
            order = rng.permutation(len(ops))
            ops = [ops[i] for i in order]
        return ops

    def sample(self, rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
        """One random transform of a (width, height) image onto itself (operations applied in order)."""
        m = identity()
        for _, op in self.operations(rng, size):
            m = op @ m
        return m


NONE = Augmentation("none", random_order=False)
LP0AP1 = Augmentation(
    "lp0ap1",
    flip_lr_p=0.5,
    flip_ud_p=0.5,
    rot90=True,
    rotate_deg=90.0,
    scale_x=(0.9, 1.1),
    scale_y=(0.9, 1.1),
    translate_frac=0.05,
)
LP0LP1 = Augmentation(
    "lp0lp1",
    rot90=True,
    rotate_deg=45.0,
    scale_x=(0.95, 1.05),
    scale_y=(0.95, 1.05),
    translate_frac=0.05,
    affine_as_one=False,
)
DYNAMICS = Augmentation("dynamics", rotate_deg=2.0, scale_x=(0.98, 1.02), scale_y=(0.98, 1.02), translate_frac=0.02)
EXACT = Augmentation("exact", flip_lr_p=0.5, flip_ud_p=0.5, rot90=True)  # the pixel-exact subset of LP0AP1
