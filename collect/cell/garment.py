"""The T-shirt: a flat short-sleeve crew-neck outline, meshed into triangles, with keypoint vertices.

Coordinates are metres in the garment frame: x across the chest, y from hem (−) to collar (+),
centred on the outline's bounding box. The mesh is a single cloth layer, so the flat shirt's
silhouette (what the overhead camera sees) is exactly the outline.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

KEYPOINT_NAMES = ("collar", "left_sleeve", "right_sleeve", "left_base", "right_base")
# The three keypoint classes of the paper's KP algorithm: collar (1), sleeves (2), base corners (2).
KEYPOINT_CLASSES = {"collar": 0, "left_sleeve": 1, "right_sleeve": 1, "left_base": 2, "right_base": 2}


@dataclass(frozen=True)
class GarmentMesh:
    vertices: np.ndarray  # (n, 2) float64, garment frame, metres
    triangles: np.ndarray  # (m, 3) int32
    outline: np.ndarray  # (k, 2) float64 polygon, counter-clockwise
    keypoints: dict[str, int]  # keypoint name -> vertex id

    @property
    def area(self) -> float:
        return float(abs(cv2.contourArea(self.outline.astype(np.float32))))


def tshirt_outline(chest_width: float, body_length: float, sleeve_length: float) -> np.ndarray:
    """Outline polygon of a flat T-shirt, adult proportions, scaled by chest width and length."""
    w = chest_width / 2
    hem_y = -body_length / 2
    shoulder_y = body_length / 2
    armpit_y = shoulder_y - 0.42 * chest_width
    neck_w = 0.36 * w  # half-width of the neck opening at the shoulder seam
    neck_depth = 0.12 * chest_width  # front scoop of the crew neck
    shoulder_x = 0.86 * w
    # Sleeves slope down from the shoulder at ~25 degrees and end in a cuff.
    angle = np.deg2rad(-25.0)
    along = np.array([np.cos(angle), np.sin(angle)])
    normal = np.array([-along[1], along[0]])
    top = np.array([shoulder_x, shoulder_y - 0.02 * chest_width])
    cuff = 0.30 * chest_width
    top_end = top + sleeve_length * along
    bottom_end = top_end - cuff * normal
    armpit = np.array([w, armpit_y])
    right = [
        (w, hem_y),
        tuple(armpit),
        tuple(bottom_end),
        tuple(top_end),
        tuple(top),
        (neck_w, shoulder_y),
    ]
    # Crew-neck scoop: a half-ellipse below the shoulder line, from right to left.
    scoop = [(neck_w * np.cos(t), shoulder_y - neck_depth * np.sin(t)) for t in np.linspace(0.0, np.pi, 9)[1:-1]]
    left = [(-x, y) for (x, y) in reversed(right)]
    poly = np.array(right + scoop + left, dtype=np.float64)
    # Counter-clockwise order: hem right → up the right side → collar → down the left side.
    poly[:, 1] -= (poly[:, 1].max() + poly[:, 1].min()) / 2
    return poly


def _resample(poly: np.ndarray, spacing: float) -> np.ndarray:
    """Points along the closed polygon, every corner kept, edges split to at most `spacing`."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        out.extend(a + (b - a) * t for t in np.arange(n) / n)
    return np.array(out)


def mesh_outline(outline: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the polygon: boundary points plus a hexagonal interior lattice, Delaunay."""
    boundary = _resample(outline, spacing)
    lo, hi = outline.min(0), outline.max(0)
    row_h = spacing * np.sqrt(3) / 2
    contour = outline.astype(np.float32).reshape(-1, 1, 2)
    interior = []
    for r, y in enumerate(np.arange(lo[1] + row_h / 2, hi[1], row_h)):
        for x in np.arange(lo[0] + (r % 2) * spacing / 2, hi[0], spacing):
            # Keep lattice points well inside, so no sliver triangles at the boundary.
            if cv2.pointPolygonTest(contour, (float(x), float(y)), True) > 0.45 * spacing:
                interior.append((x, y))
    points = np.vstack([boundary, np.array(interior).reshape(-1, 2)])
    # Delaunay via OpenCV's subdivision (float32 inside: map corners back by nearest point).
    scale = 1e3
    offset = lo - 2 * spacing
    size = int(np.ceil((hi - lo + 4 * spacing).max() * scale))
    subdiv = cv2.Subdiv2D((0, 0, size, size))
    scaled = (points - offset) * scale
    subdiv.insert([(float(x), float(y)) for x, y in scaled])
    tris = []
    for t in subdiv.getTriangleList():
        corners = t.reshape(3, 2).astype(np.float64)
        dist = np.linalg.norm(scaled[None, :, :] - corners[:, None, :], axis=2)
        ids = list(dist.argmin(1))
        if dist.min(1).max() > 1e-2:
            continue  # a triangle touching Subdiv2D's virtual outer vertices
        centroid = points[ids].mean(0)
        if cv2.pointPolygonTest(contour, (float(centroid[0]), float(centroid[1])), False) <= 0:
            continue  # outside the concave parts (neck scoop, under the sleeves)
        a, b, c = points[ids]
        if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
            ids = [ids[0], ids[2], ids[1]]  # counter-clockwise, normals up
        tris.append(ids)
    tris = np.array(tris, dtype=np.int32)
    used = np.unique(tris)
    remap = -np.ones(len(points), dtype=np.int32)
    remap[used] = np.arange(len(used))
    return points[used], remap[tris]


def build_tshirt(chest_width: float, body_length: float, sleeve_length: float, spacing: float) -> GarmentMesh:
    outline = tshirt_outline(chest_width, body_length, sleeve_length)
    vertices, triangles = mesh_outline(outline, spacing)

    def nearest(p) -> int:
        return int(np.argmin(np.linalg.norm(vertices - np.asarray(p), axis=1)))

    n_right = 6  # points on the right half before the neck scoop (see tshirt_outline)
    right_cuff = (outline[2] + outline[3]) / 2
    neck_bottom = (0.0, outline[n_right : len(outline) - n_right, 1].min())
    keypoints = {
        "collar": nearest(neck_bottom),
        "left_sleeve": nearest(right_cuff * np.array([-1, 1])),
        "right_sleeve": nearest(right_cuff),
        "left_base": nearest(outline[-1]),
        "right_base": nearest(outline[0]),
    }
    return GarmentMesh(vertices=vertices, triangles=triangles, outline=outline, keypoints=keypoints)
