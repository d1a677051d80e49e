"""The paper's folding metrics: IoU against the folded GOAL and the wrinkle penalty.

- IoU: of the final garment mask and the GOAL mask, after the rigid transform of the GOAL that best
  matches the mask — a 1 degree rotation sweep about the centres of mass (as ASM's match), then a
  local refinement of rotation (0.25 degree steps) and translation (1 px steps) — the paper's
  "after rotating and translating the goal to best match the shirt mask".
- Wrinkle penalty: the fraction of the mask's interior that OpenCV's Canny detector marks as edges
  (the paper's definition). Interior: the mask eroded by `WRINKLE_ERODE_PX` so the garment's own
  outline is not counted; Canny on the grey image after a 5x5 Gaussian blur with hysteresis
  thresholds `CANNY_LOW`/`CANNY_HIGH` (chosen here: the paper does not give its values).
"""

from __future__ import annotations

import cv2
import numpy as np

from collect.cell import perception as P

WRINKLE_ERODE_PX = 10
CANNY_LOW, CANNY_HIGH = 20, 60


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def fold_iou(mask: np.ndarray, goal: np.ndarray, step_deg: float = 1.0, refine_px: int = 6) -> tuple[float, dict]:
    """The IoU of `mask` and the best rigid transform of `goal`, and that transform
    (theta in degrees, shift in pixels from the centre-of-mass alignment)."""
    if not mask.any() or not goal.any():
        return 0.0, {"theta_deg": 0.0, "shift_px": [0.0, 0.0]}
    cm, cg = P.center_of_mass(mask), P.center_of_mass(goal)

    def score(theta: float, shift) -> float:
        return iou(mask, P.warp_mask(goal, P.rigid_matrix(theta, cg, cm + shift), mask.shape))

    thetas = np.arange(0.0, 360.0, step_deg)
    coarse = [score(t, (0.0, 0.0)) for t in thetas]
    theta, shift, best = float(thetas[int(np.argmax(coarse))]), np.zeros(2), max(coarse)
    # Coordinate ascent on (theta, dx, dy): small steps until none improves.
    moves = [(d, 0, 0) for d in (-0.25, 0.25, -0.5, 0.5)] + [
        (0, dx, dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1), (2, 0), (-2, 0), (0, 2), (0, -2))
    ]
    improved = True
    while improved:
        improved = False
        for dt, dx, dy in moves:
            cand = shift + (dx, dy)
            if np.abs(cand).max() > refine_px:
                continue
            s = score(theta + dt, cand)
            if s > best + 1e-12:
                theta, shift, best, improved = theta + dt, cand, s, True
    return best, {"theta_deg": theta % 360.0, "shift_px": shift.tolist()}


def wrinkle_penalty(rgb: np.ndarray, mask: np.ndarray) -> float:
    """Fraction of the eroded mask interior marked as edges by Canny (0 for an empty interior)."""
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * WRINKLE_ERODE_PX + 1, 2 * WRINKLE_ERODE_PX + 1))
    interior = cv2.erode(mask.astype(np.uint8), k, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    if not interior.any():
        return 0.0
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), (5, 5), 0)
    edges = cv2.Canny(grey, CANNY_LOW, CANNY_HIGH) > 0
    return float(np.count_nonzero(edges & interior) / np.count_nonzero(interior))
