"""Simulated evaluation environments with the training-time observation pipeline.

Every env offers the same small interface the harness drives:

* ``reset(seed) -> observation`` — the goal variation, start state and any perturbation are
  functions of ``seed`` (and the env's :class:`~wamkit.runtime.eval.perturb.Perturbation`);
* ``step(action) -> (observation, success, done)`` — ``success``: the env's success flag
  after the action; ``done``: the episode cannot go on (truncated / terminated);
* ``instruction`` (the current episode's task text) and ``close()``.

Observations follow :mod:`wamkit.runtime.eval.protocol` and are rendered exactly as the demo dataset
was recorded (:class:`wamkit.runtime.sim.metaworld.TaskSim`: same cameras, resolution, renderer settings,
corner cameras turned the right way up), plus ``observation.environment_state`` (Meta-World's
full 39-d observation) for oracle policies.
"""

from __future__ import annotations

import functools
from typing import Any, Sequence

import numpy as np

from wamkit.core.simulators import SimEnv
from wamkit.core.observation import FrameClock, LazyObservation
from wamkit.runtime.eval.perturb import Perturbation, SceneEditor
from wamkit.runtime.sim.metaworld import TaskSim, camera_key, quiet, task_text


class MetaWorldEnv(SimEnv):
    """One Meta-World v3 task rendered like the demo dataset, optionally perturbed.

    Observations are :class:`~wamkit.core.observation.LazyObservation`: a camera renders
    when its image is first read (``lazy=False``: every camera after every step, as before)."""

    def __init__(self, task: str, image_size: Sequence[int] = (64, 64),
                 cameras: Sequence[str] = ("corner", "gripperPOV"),
                 perturbation: Perturbation | None = None, max_steps: int = 200, lazy: bool = True) -> None:
        with quiet():
            self.sim = TaskSim(task, 0, image_size, cameras, depth=False)
        self.task = task
        self.perturbation = perturbation or Perturbation()
        self.max_steps = max_steps
        self.editor = SceneEditor(self.sim.env, tuple(cameras))
        self.instruction = task_text(task)
        self.image_shape = (*(int(x) for x in image_size), 3)
        self.clock = FrameClock(lazy)
        self._rng = np.random.default_rng(0)
        self._t = 0

    def _render(self, cam: str, noise: np.ndarray | None) -> np.ndarray:
        return self.editor.apply_noise(self.sim.render_camera(cam), noise)

    def _observation(self, obs: np.ndarray) -> LazyObservation:
        loaders = {}
        for cam in self.sim.cameras:  # noise drawn per camera in camera order, rendered or not
            noise = self.editor.noise(self.perturbation, self.image_shape, self._rng)
            loaders[f"observation.images.{camera_key(cam)}"] = functools.partial(self._render, cam, noise)
        ready = {"observation.state": np.asarray(obs[:4], dtype=np.float32),
                 "observation.environment_state": np.asarray(obs, dtype=np.float32), "task": self.instruction}
        return self.clock.observe(ready, loaders)

    def renders(self) -> int:
        return self.clock.renders

    def reset(self, seed: int, episode: int = 0) -> dict[str, Any]:
        self.clock.advance()
        p = self.perturbation
        self._rng = p.rng(seed)
        sim = self.sim
        with quiet():
            obs = sim.reset(seed, lambda: self.editor.before_reset(p, self._rng))  # (positions recomputed)
        self.instruction = self.editor.instruction(p, self.task, task_text(self.task))
        self._t = 0
        return self._observation(obs)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool]:
        a = np.clip(np.asarray(action, dtype=np.float32).reshape(-1), -1.0, 1.0)
        self.clock.advance()
        with quiet():
            obs, _, terminated, truncated, info = self.sim.env.step(a)
        self._t += 1
        done = bool(terminated or truncated) or self._t >= self.max_steps
        return self._observation(obs), bool(info.get("success", 0.0)), done

    def close(self) -> None:
        try:
            self.clock.close()  # the last observation stays readable
        finally:
            self.sim.close()


class MetaWorldExpert:
    """The task's scripted Meta-World expert behind the policy protocol (an oracle for the harness);
    it reads ``observation.environment_state``."""

    name = "expert"
    cameras: list[str] = []
    image_size = (64, 64)

    def __init__(self, task: str) -> None:
        from metaworld.policies import ENV_POLICY_MAP

        self.policy = ENV_POLICY_MAP[task]()
        self.replan_ms: list[float] = []

    def reset(self) -> None:
        pass

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        with quiet():
            a = self.policy.get_action(observation["observation.environment_state"])
        return np.clip(np.asarray(a, dtype=np.float32), -1.0, 1.0)


class PushTExpert:
    """:class:`~wamkit.runtime.sim.pusht.ScriptedPusher` behind the policy protocol."""

    name = "expert"
    cameras: list[str] = []

    def __init__(self, task: str = "pusht") -> None:
        from wamkit.runtime.sim.pusht import IMAGE_SIZE, ScriptedPusher

        self.policy, self.image_size = ScriptedPusher(), IMAGE_SIZE
        self.replan_ms: list[float] = []

    def reset(self) -> None:
        self.policy.reset()

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        return self.policy.act(observation)


class PushTEnv(SimEnv):
    """gym-pusht's Push-T (:mod:`wamkit.runtime.sim.pusht`) behind the harness's env interface;
    rendered as the Push-T dataset (one ``top`` camera at ``image_size``)."""

    def __init__(self, task: str = "pusht", image_size: Sequence[int] | None = None, cameras: Sequence[str] = (),
                 max_steps: int | None = None, perturbation: Perturbation | None = None, lazy: bool = True) -> None:
        from wamkit.runtime.sim.pusht import IMAGE_SIZE, MAX_STEPS, PushTSim

        self.sim = PushTSim(image_size or IMAGE_SIZE, max_steps or MAX_STEPS, lazy=lazy)
        self.instruction = self.sim.instruction
        self.reward: float | None = None  # gym-pusht's: coverage / 0.95, clipped to 1 (lerobot's max_reward)

    def renders(self) -> int:
        return self.sim.clock.renders

    def reset(self, seed: int, episode: int = 0) -> dict[str, Any]:
        self.reward = None
        return self.sim.reset(seed)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool]:
        obs, success, done, info = self.sim.step(action)
        self.reward = info["reward"]
        return obs, success, done

    def close(self) -> None:
        self.sim.close()
