"""A third-party simulator: ``point-reach``, a point agent driven to a goal on a 32×32 canvas.

Written against :mod:`wamkit.api` only, as a plugin author would; ``wamkit eval --env point-reach``
runs it, with its scripted expert behind ``--checkpoint expert``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from wamkit.api import FrameClock, SimEnv, Simulator

SIZE = 32


class PointReachEnv(SimEnv):
    """The agent at ``pos`` moves by ``0.1 * action`` per step; success within 0.05 of the goal."""

    def __init__(self, task: str, image_size: Sequence[int], max_steps: int, lazy: bool) -> None:
        self.image_size = tuple(int(x) for x in image_size)
        self.max_steps = max_steps
        self.clock = FrameClock(lazy)
        self.instruction = f"move the point to the {task.split('-')[-1]} goal"
        self.goal = np.zeros(2)
        self.pos = np.zeros(2)
        self.t = 0

    def _draw(self) -> np.ndarray:
        h, w = self.image_size
        img = np.zeros((h, w, 3), dtype=np.uint8)
        for xy, channel in ((self.goal, 1), (self.pos, 0)):
            r, c = int((xy[1] + 1) / 2 * (h - 1)), int((xy[0] + 1) / 2 * (w - 1))
            img[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2, channel] = 255
        return img

    def _observation(self) -> dict[str, Any]:
        ready = {"observation.state": self.pos.astype(np.float32), "task": self.instruction,
                 "observation.environment_state": np.concatenate([self.pos, self.goal]).astype(np.float32)}
        return self.clock.observe(ready, {"observation.images.top": self._draw})

    def renders(self) -> int:
        return self.clock.renders

    def reset(self, seed: int, episode: int = 0) -> dict[str, Any]:
        self.clock.advance()
        rng = np.random.default_rng(seed)
        self.pos, self.goal = rng.uniform(-0.8, 0.8, 2), rng.uniform(-0.8, 0.8, 2)
        self.t = 0
        return self._observation()

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool]:
        self.clock.advance()
        self.pos = np.clip(self.pos + 0.1 * np.clip(np.asarray(action, dtype=np.float64), -1, 1), -1, 1)
        self.t += 1
        success = bool(np.linalg.norm(self.pos - self.goal) < 0.05)
        return self._observation(), success, self.t >= self.max_steps

    def close(self) -> None:
        self.clock.close()


class PointExpert:
    """Steps straight at the goal (reads ``observation.environment_state``)."""

    name = "expert"
    cameras: list[str] = []
    image_size = (SIZE, SIZE)

    def __init__(self) -> None:
        self.replan_ms: list[float] = []

    def reset(self) -> None:
        pass

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        s = observation["observation.environment_state"]
        return np.clip((s[2:] - s[:2]) / 0.1, -1, 1).astype(np.float32)


class PointReach(Simulator):
    """A point agent reaching a goal on a 32x32 canvas (wamkit's test plugin)."""

    name = "point-reach"
    default_tasks = ("point-near", "point-far")
    action_dim = 2
    max_steps = 40
    image_size = (SIZE, SIZE)

    @classmethod
    def make(cls, task: str, *, image_size: Sequence[int], cameras: Sequence[str], max_steps: int,
             lazy: bool = True) -> SimEnv:
        return PointReachEnv(task, image_size, max_steps, lazy)

    @classmethod
    def expert(cls, task: str) -> PointExpert:
        return PointExpert()
