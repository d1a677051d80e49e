"""Gymnasium env at the primitive level: one step = one primitive, reward = change in coverage."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from collect import perception, primitives
from collect.cell import SimulationUnstable
from collect.config import PrimitiveConfig
from collect.policies import FLAT_THRESHOLD
from collect.sim import SimCell



class FoldCellEnv(gym.Env):
    """Observation {rgb, depth}; action {primitive, pick, place} in pixels; reset = crumple."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, cell: dict | None = None, primitive_config: dict | None = None, render_mode: str | None = None):
        self.cell = SimCell(cell)
        self.primitive_config = PrimitiveConfig(**(primitive_config or {}))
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
        self._obs = None

    def _observation(self) -> dict[str, np.ndarray]:
        self._obs = self.cell.observe()
        return {"rgb": self._obs.rgb, "depth": self._obs.depth}

    def _coverage(self) -> float:
        return perception.coverage(perception.garment_mask(self._obs.rgb))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.cell.reset()
        primitives.crumple(self.cell, self.np_random, cfg=self.primitive_config)
        obs = self._observation()
        return obs, {"coverage": self._coverage()}

    def step(self, action):
        if self._obs is None:
            raise RuntimeError("step() before reset()")
        index = int(action["primitive"])
        if not 0 <= index < len(primitives.PRIMITIVES):
            raise ValueError(f"action['primitive']={index}: expected 0..{len(primitives.PRIMITIVES) - 1} {primitives.PRIMITIVES}")
        name = primitives.PRIMITIVES[index]
        before = self._coverage()
        info: dict[str, Any] = {"primitive": name}
        try:
            result = primitives.run_primitive(
                self.cell, self._obs, name, action["pick"], action["place"], self.np_random, cfg=self.primitive_config
            )
            info["result"] = result.to_dict()
            unstable = False
        except SimulationUnstable as err:
            info["unstable"] = str(err)  # the cell is back at the flat shirt: end the episode
            unstable = True
        obs = self._observation()
        after = self._coverage()
        info["coverage"] = after
        return obs, float(after - before), bool(after >= FLAT_THRESHOLD and not unstable), unstable, info

    def render(self):
        return None if self._obs is None else self._obs.rgb

    def close(self):
        self.cell.close()
