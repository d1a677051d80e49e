"""Gymnasium env at the primitive level: one step = one primitive, reward = change in coverage."""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from collect.cell import Cell, primitives
from collect.cell.config import PrimitiveConfig, parse
from collect.compose import make_cell
from collect.policies import Action
from collect.recording.rollout import Episode

_FORKED_AFTER_EGL = False  # this process was forked from one with an EGL display open


def _note_fork() -> None:
    global _FORKED_AFTER_EGL
    egl = sys.modules.get("mujoco.egl")
    _FORKED_AFTER_EGL = _FORKED_AFTER_EGL or getattr(egl, "EGL_DISPLAY", None) is not None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_note_fork)


def _refuse_forked_renderer(cell) -> None:
    """Mesa's EGL hangs (measured: forever) on the first render in a child forked after its
    parent rendered; an error is better than a hung vector env."""
    from collect.cell.sim import SimCell  # at call time: keeps mujoco out of start-up

    if _FORKED_AFTER_EGL and isinstance(cell, SimCell):
        raise RuntimeError(
            "this process was forked after its parent opened a MuJoCo EGL renderer, where rendering hangs; "
            "create the vector env with vector_kwargs={'context': 'spawn'} (or 'forkserver')"
        )


class FoldCellEnv(gym.Env):
    """Observation {rgb, depth}; action {primitive, pick, place} in pixels; reset = crumple.

    `cell` is a Cell, a cell config (with `_target_`) or overrides of the default simulated cell."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self, cell=None, primitive_config: dict | None = None, render_mode: str | None = None, start: str = "crumpled"
    ):
        self.cell = make_cell(cell)
        self.primitive_config = primitive_config
        self.start = start
        self.render_mode = render_mode
        w, h = self.cell.camera.width, self.cell.camera.height
        max_px = np.array([w - 1, h - 1], dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
                "depth": spaces.Box(0.0, 10.0, (h, w), np.float32),
            }
        )
        self.action_space = spaces.Dict(
            {
                "primitive": spaces.Discrete(len(primitives.PRIMITIVES)),
                "pick": spaces.Box(np.zeros(2, np.float32), max_px, dtype=np.float32),
                "place": spaces.Box(np.zeros(2, np.float32), max_px, dtype=np.float32),
            }
        )
        self._episode: Episode | None = None

    @staticmethod
    def _observation(obs) -> dict[str, np.ndarray]:
        return {"rgb": obs.rgb, "depth": obs.depth}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        _refuse_forked_renderer(self.cell)
        self._episode = Episode(self.cell, self.np_random, self.primitive_config, privileged=False)
        obs = self._episode.start(self.start)
        return self._observation(obs), {"coverage": obs.coverage}

    def step(self, action):
        ep = self._episode
        if ep is None or ep.observation is None:
            raise RuntimeError("step() before reset()")
        index = int(action["primitive"])
        if not 0 <= index < len(primitives.PRIMITIVES):
            raise ValueError(
                f"action['primitive']={index}: expected 0..{len(primitives.PRIMITIVES) - 1} {primitives.PRIMITIVES}"
            )
        name = primitives.PRIMITIVES[index]
        before = ep.observation.coverage
        info: dict[str, Any] = {"primitive": name}
        tr = ep.step(Action(name, action["pick"], action["place"]))
        if tr is None:  # unstable: the cell is back at the flat shirt; the episode is truncated
            info["unstable"] = ep.ended
            obs = self.cell.observe()
            return self._observation(obs), 0.0, False, True, {**info, "coverage": obs.coverage}
        info["result"] = tr.result.to_dict()
        after = tr.next_observation.coverage
        info["coverage"] = after
        return (
            self._observation(tr.next_observation),
            float(after - before),
            bool(tr.next_observation.flat),
            False,
            info,
        )

    def render(self):
        ep = self._episode
        return None if ep is None or ep.observation is None else ep.observation.rgb

    def close(self):
        self.cell.close()


OBS_MODES = ("rgb", "rgbd", "mask")
DEFAULT_DEPTH_RANGE = (0.5, 0.8)  # m along the optical axis: the default cell's mat lies at 0.777 m


class FoldCellPickPlaceEnv(gym.Env):
    """The flattening task for RL libraries: one flattening pick-and-place per step.

    Action `Box(-1, 1, (4,))`: pick (u, v), place (u, v), each mapped linearly from [-1, 1] onto
    the camera image's pixels ([0, W-1] and [0, H-1]). Reward: the change in coverage (fraction of
    the flat shirt's mask). Terminated at the flat threshold (96 %), truncated after `max_actions`
    or when the simulation went unstable (`info["unstable"]`). Reset: crumple with the env's seed.

    Observation: a `resolution` x `resolution` uint8 image, channels last. The camera image is
    letterboxed, not cropped: scaled (cv2.INTER_AREA) to `resolution` along its longer side and
    padded with zeros above and below (640x360 at 128: rows 28..99 hold the image), so the whole
    image that actions address and coverage counts is in view. `obs`: "rgb" (3 channels), "rgbd"
    (a 4th: depth linear over `depth_range` m, 0 at the near end, 255 at the far end, clipped) or
    "mask" (1 channel, the garment mask area-scaled and thresholded at half: 0 or 255).
    `info["coverage"]` holds the coverage after reset and after each step.

    Vector envs: each worker builds its own cell (pass `cell` as a config, not a Cell) and opens
    its renderer on its first reset. Once the parent process has rendered, forked workers would
    hang on their first render (they raise instead): pass `vector_kwargs={"context": "spawn"}`
    (or "forkserver") to `gymnasium.make_vec`, SB3's `SubprocVecEnv(start_method="spawn")`."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        cell=None,
        primitive_config: dict | None = None,
        obs: str = "rgb",
        resolution: int = 128,
        max_actions: int = 100,
        depth_range: tuple[float, float] = DEFAULT_DEPTH_RANGE,
        render_mode: str | None = None,
    ):
        if obs not in OBS_MODES:
            raise ValueError(f"obs={obs!r}: expected one of {list(OBS_MODES)}")
        if (
            isinstance(resolution, bool)
            or not isinstance(resolution, (int, np.integer))
            or not 16 <= resolution <= 1024
        ):
            raise ValueError(f"resolution={resolution!r}: expected an integer in [16, 1024]")
        if isinstance(max_actions, bool) or not isinstance(max_actions, (int, np.integer)) or max_actions < 1:
            raise ValueError(f"max_actions={max_actions!r}: expected a positive integer")
        try:
            near, far = (float(x) for x in depth_range)
        except (TypeError, ValueError):
            raise ValueError(f"depth_range={depth_range!r}: expected (near, far) in metres") from None
        if not (np.isfinite(near) and np.isfinite(far) and 0 <= near < far):
            raise ValueError(f"depth_range={depth_range!r}: expected finite (near, far) m with 0 <= near < far")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: expected None or one of {self.metadata['render_modes']}")
        if not (cell is None or isinstance(cell, (Cell, Mapping))):
            raise ValueError(f"cell={cell!r}: expected a Cell, a cell config mapping or None")
        if isinstance(primitive_config, PrimitiveConfig):
            self.primitive_config = primitive_config
        elif primitive_config is None or isinstance(primitive_config, Mapping):
            self.primitive_config = parse(PrimitiveConfig, primitive_config, "primitive_config")
        else:
            raise ValueError(
                f"primitive_config={primitive_config!r}: expected a mapping of primitives settings or None"
            )
        self.cell = make_cell(cell)  # builds the model only; the renderer opens on the first observation
        self.obs_mode, self.resolution, self.max_actions = obs, int(resolution), int(max_actions)
        self.depth_range = (near, far)
        self.render_mode = render_mode
        w, h = self.cell.camera.width, self.cell.camera.height
        self._scale = np.array([w - 1, h - 1], dtype=np.float64) / 2
        s = self.resolution / max(w, h)
        self._content = (max(1, round(w * s)), max(1, round(h * s)))  # (width, height) of the scaled image
        channels = {"rgb": 3, "rgbd": 4, "mask": 1}[obs]
        self.observation_space = spaces.Box(0, 255, (self.resolution, self.resolution, channels), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._episode: Episode | None = None

    def _letterbox(self, image: np.ndarray) -> np.ndarray:
        small = cv2.resize(image, self._content, interpolation=cv2.INTER_AREA)
        cw, ch = self._content
        top, left = (self.resolution - ch) // 2, (self.resolution - cw) // 2
        out = np.zeros((self.resolution, self.resolution, *small.shape[2:]), small.dtype)
        out[top : top + ch, left : left + cw] = small
        return out

    def _observation(self, obs) -> np.ndarray:
        if self.obs_mode == "mask":
            m = self._letterbox(obs.mask.astype(np.float32))
            return np.where(m >= 0.5, 255, 0).astype(np.uint8)[..., None]
        rgb = self._letterbox(obs.rgb)
        if self.obs_mode == "rgb":
            return rgb
        near, far = self.depth_range
        # Resized in metres, then quantised: the padding stays 0 like the colour channels.
        d = self._letterbox(np.clip((obs.depth - near) / (far - near), 0.0, 1.0).astype(np.float32))
        d8 = np.rint(d * 255).astype(np.uint8)
        return np.concatenate([rgb, d8[..., None]], axis=2)

    def pixels(self, action) -> tuple[np.ndarray, np.ndarray]:
        """The pick and place pixels (u, v) of an action in [-1, 1]^4."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action shape {a.shape}: expected (4,) = pick (u, v), place (u, v) in [-1, 1]")
        if not np.all(np.isfinite(a)) or np.abs(a).max() > 1.0:
            raise ValueError(f"action={a.tolist()}: expected 4 finite values in [-1, 1]")
        return (a[:2] + 1) * self._scale, (a[2:] + 1) * self._scale

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        _refuse_forked_renderer(self.cell)
        self._episode = Episode(self.cell, self.np_random, self.primitive_config, privileged=False)
        obs = self._episode.start("crumpled")
        return self._observation(obs), {"coverage": float(obs.coverage)}

    def step(self, action):
        ep = self._episode
        if ep is None or ep.observation is None:
            raise RuntimeError("step() before reset()")
        if ep.ended is not None:
            raise RuntimeError(f"step() after the episode ended ({ep.ended}): reset() first")
        pick, place = self.pixels(action)
        before = ep.observation.coverage
        tr = ep.step(Action("flatten", pick, place))
        if tr is None:  # unstable: the cell is back at the flat shirt; the episode is truncated
            obs = self.cell.observe()
            return (
                self._observation(obs),
                0.0,
                False,
                True,
                {"coverage": float(obs.coverage), "grasped": 0, "unstable": ep.ended},
            )
        after = tr.next_observation.coverage
        info = {"coverage": float(after), "grasped": int(tr.result.grasped)}
        terminated = bool(tr.next_observation.flat)
        truncated = not terminated and ep.steps >= self.max_actions
        return self._observation(tr.next_observation), float(after - before), terminated, truncated, info

    def render(self):
        ep = self._episode
        return None if ep is None or ep.observation is None else ep.observation.rgb

    def close(self):
        self.cell.close()
