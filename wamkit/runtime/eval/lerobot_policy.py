"""A wamkit checkpoint as a lerobot policy, and a Meta-World env in lerobot's gym layout.

:class:`WamLeRobotPolicy` is an ``nn.Module`` with lerobot's policy methods on lerobot-style
batches, so lerobot's tooling (``lerobot.scripts.lerobot_eval.rollout``, its processor
pipelines) can drive it:

* ``predict_action_chunk(batch) -> [B, Ha, A]`` and ``select_action(batch) -> [B, A]``, where
  ``batch`` holds ``observation.images.<cam>`` float ``[B, 3, H, W]`` in [0, 1],
  ``observation.state`` ``[B, S]`` and ``task`` (a string or one per sample); actions come
  back in dataset units — wamkit's own normalisation is inside, so lerobot's pre/post
  processors for it are identity pipelines (:func:`identity_processors`);
* ``select_action`` keeps a queue of the first ``n_action_steps`` actions of each chunk
  (lerobot's convention; default: the run's re-plan interval) and ``reset()`` empties it.

:class:`MetaWorldGymEnv` exposes :class:`~wamkit.runtime.eval.envs.MetaWorldEnv` with lerobot's
observation keys (``pixels/<cam>`` uint8, ``agent_pos``), ``task_description`` and
``info["is_success"]``, so it can be vectorised and passed to lerobot's ``rollout``.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from torch import nn

from wamkit.runtime.eval.policy import WamPolicy


class WamLeRobotPolicy(nn.Module):
    """lerobot's policy interface over a wamkit run or checkpoint (see module doc)."""

    name = "wamkit"

    def __init__(self, path: str | Path, n_action_steps: int | None = None, **kwargs: Any) -> None:
        super().__init__()
        self.wam = WamPolicy(path, **kwargs)
        self.model = self.wam.model  # registered: .to(), .eval(), parameters() work as for any policy
        steps = int(n_action_steps or self.wam.replan)
        self.config = SimpleNamespace(type="wamkit", n_action_steps=steps, chunk_size=self.wam.horizon,
                                      device=str(self.wam.device), image_features=list(self.wam.cameras))
        self._queue: deque[torch.Tensor] = deque()

    @classmethod
    def from_pretrained(cls, path: str | Path, **kwargs: Any) -> "WamLeRobotPolicy":
        return cls(path, **kwargs)

    def reset(self) -> None:
        self._queue.clear()
        self.wam.reset()

    def _unpack(self, batch: dict[str, Any]):
        images = {}
        for c in self.wam.cameras:
            key = f"observation.images.{c}"
            if key not in batch:
                from wamkit.runtime.eval.protocol import PolicyError

                raise PolicyError(f"batch has no {key!r} (have: {', '.join(sorted(batch))})")
            images[c] = batch[key]
        state = batch["observation.state"]
        b = state.shape[0]
        task = batch.get("task", "")
        tasks = [task] * b if isinstance(task, str) else list(task)
        return images, state, tasks

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any]) -> torch.Tensor:
        """``[B, Ha, A]`` in dataset units."""
        return self.wam.predict_chunk(*self._unpack(batch))

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any]) -> torch.Tensor:
        """``[B, A]``: the next queued action; a new chunk when the queue is empty."""
        if not self._queue:
            chunk = self.predict_action_chunk(batch)[:, :self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))
        return self._queue.popleft()

    def forward(self, batch: dict[str, Any]):
        raise NotImplementedError("train wamkit models with `wamkit train`; this adapter is for inference")


def identity_processors():
    """(preprocessor, postprocessor) identity pipelines for lerobot's ``rollout``: observation
    batches in, action tensors out (wamkit normalises inside the policy)."""
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action

    return (PolicyProcessorPipeline(steps=[]),
            PolicyProcessorPipeline(steps=[], to_transition=policy_action_to_transition,
                                    to_output=transition_to_policy_action))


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
