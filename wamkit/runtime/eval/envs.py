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

from wamkit.runtime.eval.observation import FrameClock, LazyObservation
from wamkit.runtime.eval.perturb import Perturbation, SceneEditor
from wamkit.runtime.sim.metaworld import TaskSim, camera_key, quiet, task_text


class MetaWorldEnv:
    """One Meta-World v3 task rendered like the demo dataset, optionally perturbed.

    Observations are :class:`~wamkit.runtime.eval.observation.LazyObservation`: a camera renders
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

    def reset(self, seed: int) -> dict[str, Any]:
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


class ExpertPolicy:
    """The task's scripted expert behind the policy protocol (an oracle for the harness): Meta-World's
    own, or :class:`~wamkit.runtime.sim.pusht.ScriptedPusher` for ``pusht``."""

    cameras: list[str] = []
    image_size = (64, 64)

    def __init__(self, task: str) -> None:
        self.name = "expert"
        if task == "pusht":
            from wamkit.runtime.sim.pusht import IMAGE_SIZE, ScriptedPusher

            self.policy, self.image_size = ScriptedPusher(), IMAGE_SIZE
            return
        from metaworld.policies import ENV_POLICY_MAP

        self.policy = ENV_POLICY_MAP[task]()

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        if hasattr(self.policy, "act"):
            return self.policy.act(observation)
        with quiet():
            a = self.policy.get_action(observation["observation.environment_state"])
        return np.clip(np.asarray(a, dtype=np.float32), -1.0, 1.0)


def make_libero(task: str, image_size: Sequence[int] = (256, 256), cameras: Sequence[str] = (),
                max_steps: int | None = None, perturbation: Perturbation | None = None, lazy: bool = True):
    """A LIBERO task named ``<suite>/<task id>`` (e.g. ``libero_spatial/0``) for the harness
    (robosuite renders its cameras in every step: ``lazy`` is not used yet)."""
    from wamkit.runtime.eval.libero import make_libero_env

    suite, _, tid = task.partition("/")
    if not tid.isdigit():
        raise ValueError(f"LIBERO task {task!r}: expected '<suite>/<task id>', e.g. libero_spatial/0")
    return make_libero_env(suite, int(tid), image_size, max_steps=max_steps)


class PushTEnv:
    """gym-pusht's Push-T (:mod:`wamkit.runtime.sim.pusht`) behind the harness's env interface;
    rendered as the Push-T dataset (one ``top`` camera at ``image_size``)."""

    def __init__(self, task: str = "pusht", image_size: Sequence[int] | None = None, cameras: Sequence[str] = (),
                 max_steps: int | None = None, perturbation: Perturbation | None = None, lazy: bool = True) -> None:
        from wamkit.runtime.sim.pusht import IMAGE_SIZE, MAX_STEPS, PushTSim

        self.sim = PushTSim(image_size or IMAGE_SIZE, max_steps or MAX_STEPS, lazy=lazy)
        self.clock = self.sim.clock
        self.instruction = self.sim.instruction
        self.reward: float | None = None
        """gym-pusht's reward after the last step (coverage / 0.95, clipped to 1; lerobot's max_reward)."""

    def reset(self, seed: int) -> dict[str, Any]:
        self.reward = None
        return self.sim.reset(seed)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool]:
        obs, success, done, info = self.sim.step(action)
        self.reward = info["reward"]
        return obs, success, done

    def close(self) -> None:
        self.sim.close()


def check_env(name: str) -> None:
    """Raise a clear error before any worker starts when ``name`` cannot run here."""
    if name == "libero":
        from wamkit.runtime.eval.libero import _import_libero, find_assets

        _import_libero()
        find_assets(None)
    elif name == "pusht":
        try:
            import gym_pusht  # noqa: F401
        except ImportError:
            raise ValueError("Push-T needs gym-pusht (the `sim` extra): run `bash scripts/setup.sh`") from None
    elif name not in ENVS:
        raise ValueError(f"unknown env {name!r} (allowed: {', '.join(ENVS)})")


def check_tasks(env: str, tasks) -> None:
    """Raise a clear error, before any worker starts, for a Meta-World or Push-T task that does not exist."""
    if env == "pusht":
        bad = [t for t in tasks if t != "pusht"]
        if bad:
            raise ValueError(f"unknown Push-T task(s) {', '.join(map(repr, bad))} (allowed: pusht)")
        return
    if env != "metaworld":
        return
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    bad = [t for t in tasks if t not in ALL_V3_ENVIRONMENTS]
    if bad:
        raise ValueError(f"unknown Meta-World task(s) {', '.join(map(repr, bad))} (allowed: the 50 v3 tasks, e.g. "
                         f"{', '.join(list(ALL_V3_ENVIRONMENTS)[:4])}, ...; `python -c \"import metaworld.env_dict as d; "
                         f"print(*d.ALL_V3_ENVIRONMENTS)\"` lists them)")


ENVS = {"metaworld": MetaWorldEnv, "libero": make_libero, "pusht": PushTEnv}
"""Env factories by ``--env`` name: ``factory(task, image_size, cameras, max_steps, lazy)``."""
LOCKSTEP_ENVS = frozenset({"metaworld", "pusht"})
"""Envs whose randomness is their own (seeded at each reset): several can run interleaved in
one process (lockstep evaluation). LIBERO's robosuite seeds numpy's global generator."""
