"""Gymnasium env at the primitive level: one step = one primitive, reward = change in coverage."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from collect import primitives
from collect.config import make_cell
from collect.policies import Action
from collect.rollout import Episode


class FoldCellEnv(gym.Env):
    """Observation {rgb, depth}; action {primitive, pick, place} in pixels; reset = crumple.

    `cell` is a Cell, a cell config (with `_target_`) or overrides of the default simulated cell."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, cell=None, primitive_config: dict | None = None, render_mode: str | None = None, start: str = "crumpled"):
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
        self._episode = Episode(self.cell, self.np_random, self.primitive_config, privileged=False)
        obs = self._episode.start(self.start)
        return self._observation(obs), {"coverage": obs.coverage}

    def step(self, action):
        ep = self._episode
        if ep is None or ep.observation is None:
            raise RuntimeError("step() before reset()")
        index = int(action["primitive"])
        if not 0 <= index < len(primitives.PRIMITIVES):
            raise ValueError(f"action['primitive']={index}: expected 0..{len(primitives.PRIMITIVES) - 1} {primitives.PRIMITIVES}")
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
        return self._observation(tr.next_observation), float(after - before), bool(tr.next_observation.flat), False, info

    def render(self):
        ep = self._episode
        return None if ep is None or ep.observation is None else ep.observation.rgb

    def close(self):
        self.cell.close()
