"""Pinhole camera model: intrinsics, extrinsics, pixel <-> world through the depth image.

Pixel (u, v) has its centre at integer coordinates, u to the right, v down (OpenCV convention).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraInfo:
    width: int
    height: int
    intrinsics: np.ndarray  # (3, 3) K with fx, fy, cx, cy
    world_from_camera: np.ndarray  # (4, 4), camera frame: x right, y down, z forward (optical axis)

    @property
    def camera_from_world(self) -> np.ndarray:
        return np.linalg.inv(self.world_from_camera)

    def check_pixel(self, pixel, name: str = "pixel") -> np.ndarray:
        p = np.asarray(pixel, dtype=np.float64)
        if p.shape != (2,):
            raise ValueError(f"{name}={pixel!r}: expected (u, v)")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"{name}={tuple(float(x) for x in p)}: expected finite pixel coordinates")
        if not (0 <= p[0] <= self.width - 1 and 0 <= p[1] <= self.height - 1):
            raise ValueError(
                f"{name}={tuple(float(x) for x in p)}: outside the image; expected u in [0, {self.width - 1}], "
                f"v in [0, {self.height - 1}]"
            )
        return p

    def project(self, points) -> np.ndarray:
        """World points (..., 3) → continuous pixels (..., 2)."""
        pts = np.asarray(points, dtype=np.float64)
        cam = pts @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3]
        uvw = cam @ self.intrinsics.T
        return uvw[..., :2] / uvw[..., 2:3]

    def visible(self, points, depth_image: np.ndarray, tolerance: float) -> np.ndarray:
        """(N,) bool: world points whose pixel is in the image and whose depth there is at most
        `tolerance` (m) nearer than the point itself, i.e. nothing lies over them (a cloth vertex's
        own surface is one radius nearer; a layer on it three radii)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        z_cam = (pts @ self.camera_from_world[:3, :3].T + self.camera_from_world[:3, 3])[:, 2]
        uv = np.round(self.project(pts)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
        uv = uv.clip(0, [self.width - 1, self.height - 1])
        return inside & (depth_image[uv[:, 1], uv[:, 0]] >= z_cam - tolerance)

    def deproject(self, pixel, depth_image: np.ndarray) -> np.ndarray:
        """Pixel (u, v) → world point of the surface seen there, using the metric depth image."""
        p = self.check_pixel(pixel)
        u, v = int(round(p[0])), int(round(p[1]))
        z = float(depth_image[v, u])
        if not np.isfinite(z) or z <= 0:
            raise ValueError(f"pixel {(u, v)}: no valid depth ({z!r})")
        return self.deproject_depth(p, z)

    def deproject_depth(self, pixel, z: float) -> np.ndarray:
        k = self.intrinsics
        p = np.asarray(pixel, dtype=np.float64)
        cam = np.array([(p[0] - k[0, 2]) / k[0, 0] * z, (p[1] - k[1, 2]) / k[1, 1] * z, z])
        return self.world_from_camera[:3, :3] @ cam + self.world_from_camera[:3, 3]

    def ray_to_plane(self, pixel, plane_z: float = 0.0) -> np.ndarray:
        """World point where the pixel's ray meets the horizontal plane z = plane_z."""
        k = self.intrinsics
        p = self.check_pixel(pixel)
        d = self.world_from_camera[:3, :3] @ np.array([(p[0] - k[0, 2]) / k[0, 0], (p[1] - k[1, 2]) / k[1, 1], 1.0])
        o = self.world_from_camera[:3, 3]
        return o + d * (plane_z - o[2]) / d[2]

    def to_dict(self) -> dict:
        return {
            "width": self.width,
            "height": self.height,
            "K": self.intrinsics.tolist(),
            "world_from_camera": self.world_from_camera.tolist(),
        }


def overhead_camera(width: int, height: int, fovy_deg: float, center_xy, distance: float) -> CameraInfo:
    """A camera straight above `center_xy` at `distance`, image right = world +x, image up = world +y."""
    fy = (height / 2) / np.tan(np.deg2rad(fovy_deg) / 2)
    k = np.array([[fy, 0.0, (width - 1) / 2], [0.0, fy, (height - 1) / 2], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    # Camera x = world x, camera y (image down) = world -y, camera z (forward) = world -z.
    t[:3, :3] = np.diag([1.0, -1.0, -1.0])
    t[:3, 3] = [center_xy[0], center_xy[1], distance]
    return CameraInfo(width=width, height=height, intrinsics=k, world_from_camera=t)
