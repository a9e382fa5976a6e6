"""A Meta-World env in lerobot's gym layout.

:class:`MetaWorldGymEnv` exposes :class:`~wamkit.runtime.eval.envs.MetaWorldEnv` with lerobot's
observation keys (``pixels/<cam>`` uint8, ``agent_pos``), ``task_description`` and
``info["is_success"]``, so it can be vectorised and passed to lerobot's ``rollout`` (and is the
env of the ``lerobot_env_wamkit`` plugin). wamkit checkpoints as lerobot policies are the
``lerobot_policy_wamkit`` plugin (``plugins/lerobot_policy_wamkit``, ``wamkit export``).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _gym():
    import gymnasium as gym

    return gym


class MetaWorldGymEnv(_gym().Env):
    """A :class:`~wamkit.runtime.eval.envs.MetaWorldEnv` in lerobot's gym observation layout."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str, image_size=(64, 64), cameras=("corner", "gripperPOV"), max_steps: int = 200,
                 perturbation=None) -> None:
        from gymnasium import spaces

        from wamkit.runtime.eval.envs import MetaWorldEnv
        from wamkit.runtime.sim.metaworld import camera_key

        self.inner = MetaWorldEnv(task, image_size, cameras, perturbation, max_steps)
        self.keys = [camera_key(c) for c in cameras]
        h, w = image_size
        self.observation_space = spaces.Dict({
            "pixels": spaces.Dict({k: spaces.Box(0, 255, (h, w, 3), np.uint8) for k in self.keys}),
            "agent_pos": spaces.Box(-np.inf, np.inf, (4,), np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self._max_episode_steps = max_steps
        self.task = task
        self.task_description = self.inner.instruction
        self._last: dict[str, Any] | None = None

    def _obs(self, o: dict[str, Any]) -> dict[str, Any]:
        self._last = o
        return {"pixels": {k: o[f"observation.images.{k}"] for k in self.keys}, "agent_pos": o["observation.state"]}

    def reset(self, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        o = self.inner.reset(int(seed if seed is not None else 0))
        self.task_description = self.inner.instruction
        return self._obs(o), {"is_success": False}

    def step(self, action):
        o, success, done = self.inner.step(np.asarray(action))
        return self._obs(o), float(success), bool(success), bool(done and not success), {"is_success": success}

    def render(self):
        if self._last is None:
            return None
        return np.concatenate([self._last[f"observation.images.{k}"] for k in self.keys], axis=1)

    def close(self) -> None:
        self.inner.close()
