"""The low-level interface of a fold cell, as the real cell offers it (PyReach Gym's shape).

A primitive only ever calls these methods, so it runs unchanged on `SimCell` and on a real cell.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from collect.camera import CameraInfo


class CellError(RuntimeError):
    """A command the cell could not carry out."""


class SimulationUnstable(CellError):
    """The simulation produced a non-finite or non-physical state; the cell has been reset."""


@dataclass(frozen=True)
class Observation:
    rgb: np.ndarray  # (H, W, 3) uint8, overhead colour camera
    depth: np.ndarray  # (H, W) float32, metres along the optical axis
    camera: CameraInfo
    tool_position: np.ndarray  # (3,) m, world frame
    tool_quaternion: np.ndarray  # (4,) w, x, y, z; top-down
    gripper_closed: bool
    time: float  # s since the cell was reset


TOP_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # tool z axis pointing down (180 deg about x)


class Cell(abc.ABC):
    """Observe; move the tool to a Cartesian pose under speed/acceleration limits; open/close."""

    @property
    @abc.abstractmethod
    def camera(self) -> CameraInfo: ...

    @property
    @abc.abstractmethod
    def workspace_bounds(self) -> np.ndarray:
        """(2, 2) [[x_min, y_min], [x_max, y_max]] of the worksurface in world metres (z = 0)."""

    @property
    def workspace_center(self) -> np.ndarray:
        return self.workspace_bounds.mean(axis=0)

    @property
    @abc.abstractmethod
    def nominal_speed(self) -> float:
        """The tool's default Cartesian speed limit (m/s); slower motions are fractions of it."""

    @abc.abstractmethod
    def observe(self) -> Observation: ...

    @abc.abstractmethod
    def move_tool(self, position, speed: float | None = None, acceleration: float | None = None) -> None:
        """Move the tool tip to `position` (world m), top-down, along a straight line."""

    @abc.abstractmethod
    def close_gripper(self, layer_depth: float | None = None) -> int:
        """Close the jaws; returns how much was grasped (sim: cloth vertices; real: 1 or 0).

        `layer_depth` is how far below the tip the jaws reach (a real gripper: its jaw length)."""

    @abc.abstractmethod
    def open_gripper(self) -> None: ...

    @abc.abstractmethod
    def stow(self) -> None:
        """Move the arm out of the camera's view."""

    @abc.abstractmethod
    def settle(self) -> None:
        """Wait until the garment is at rest (or a timeout) before the next observation."""
