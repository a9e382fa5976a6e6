"""The gym side: lerobot's reset seeds mapped onto wamkit's episodes, and the vectorised envs.

**Seed rule.** lerobot-eval resets sub-env ``i`` of batch ``b`` with the seed
``s = --seed + b·batch_size + i`` (``--seed`` + lerobot's episode index; each task starts again
at ``--seed``). :class:`WamkitSuiteEnv` reads ``s`` as wamkit's **episode index** ``k = s`` and
resets the scene with the seed wamkit's harness gives episode ``k`` of the task,
``episode_seed(wamkit_seed, task, k) = SeedSequence([wamkit_seed, crc32(task), k, 0xE7A1])``
(:func:`wamkit.runtime.eval.spec.episode_seed`); the perturbation is then drawn from that seed
exactly as in ``wamkit eval``. So ``lerobot-eval --seed=0 --eval.n_episodes=N`` runs the episodes
``0 .. N-1`` of ``wamkit eval --seed <env.wamkit_seed> --episodes N``, whatever the batch size.

**Noise rule.** ``wamkit eval`` seeds torch's and numpy's global generators with an episode's seed
before it starts (``run_episode``; lockstep gives each episode a generator in the same state). A
single in-process sub-env (``--eval.batch_size=1``) does the same at each reset
(``seed_noise``), before the scene resets, so a wamkit policy draws the flow noise it draws in
``wamkit eval --batch 1``: one seed, one rollout (a lerobot sampling peer matches too when
``wamkit eval`` loads it with ``load_peer(..., seed=None)``; by default the peer adapter re-seeds
its own generator with 0). With several sub-envs, or tasks run in parallel threads
(``env.max_parallel_tasks`` > 1), the noise is not seeded per episode and the rollouts differ
(the scenes do not).
"""

from __future__ import annotations

import functools
import hashlib
import json
from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np


def episode_index(reset_seed: Any) -> int:
    """wamkit's episode index for lerobot's reset seed ``s``: ``k = s`` (see the module doc)."""
    if reset_seed is None:
        raise ValueError("wamkit_metaworld: reset() needs a seed, the wamkit episode index (lerobot-eval passes "
                         "--seed + episode index; do not run it with --seed=null)")
    k = int(reset_seed)
    if k != reset_seed or k < 0:
        raise ValueError(f"wamkit_metaworld: reset seed {reset_seed!r} is not a wamkit episode index (an integer >= 0; "
                         f"lerobot-eval's --seed must be >= 0)")
    return k


def scene_seed(wamkit_seed: int, task: str, reset_seed: Any) -> int:
    """The seed ``wamkit eval --seed wamkit_seed`` gives the episode that lerobot's ``reset_seed`` names."""
    from wamkit.interop import episode_seed

    return episode_seed(int(wamkit_seed), task, episode_index(reset_seed))


def observation_digest(obs: dict[str, Any]) -> str:
    """SHA-1 of an observation in lerobot's gym layout: camera images (by key), then ``agent_pos``."""
    h = hashlib.sha1()
    for key in sorted(obs["pixels"]):
        h.update(key.encode())
        h.update(np.ascontiguousarray(obs["pixels"][key]).tobytes())
    h.update(np.asarray(obs["agent_pos"], dtype=np.float32).tobytes())
    return h.hexdigest()


class WamkitSuiteEnv(gym.Wrapper):
    """One Meta-World task of wamkit's robustness suite (one cell: an axis at a level, or clean)
    in lerobot's gym layout, seeded by the rule of the module doc.

    Wraps :class:`wamkit.runtime.eval.lerobot_policy.MetaWorldGymEnv` (``pixels/<cam>`` uint8,
    ``agent_pos``, ``task_description``, ``info["is_success"]``; terminated on success, truncated
    after ``episode_length`` steps). With ``episodes_dir`` every finished episode writes
    ``<episodes_dir>/<cell>/<task>/<k:03d>.json`` (the layout and fields of ``wamkit eval``'s
    ``episodes/`` records: seed, instruction, success, steps, ``actions_sha1`` of the float32
    actions the policy gave, plus the reset seed and ``observation_sha1`` of the first observation).
    """

    def __init__(self, task: str, axis: str = "none", level: int = 0, *, wamkit_seed: int = 0,
                 episode_length: int = 200, cameras: Sequence[str] = ("corner", "gripperPOV"),
                 image_size: Sequence[int] = (64, 64), episodes_dir: str | None = None,
                 seed_noise: bool = False) -> None:
        from wamkit.interop import MetaWorldGymEnv
        from wamkit.interop import Perturbation

        self.perturbation = Perturbation(axis, int(level))
        super().__init__(MetaWorldGymEnv(task, image_size=tuple(image_size), cameras=tuple(cameras),
                                         max_steps=int(episode_length), perturbation=self.perturbation))
        self.task_name = task
        self.wamkit_seed = int(wamkit_seed)
        self.episodes_dir = Path(episodes_dir) if episodes_dir else None
        self.seed_noise = bool(seed_noise)
        self._record: dict[str, Any] | None = None
        self._digest = hashlib.sha1()

    @property
    def cell(self) -> str:
        return self.perturbation.label

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        k = episode_index(seed)
        ep_seed = scene_seed(self.wamkit_seed, self.task_name, k)
        if self.seed_noise:  # the noise rule of the module doc: as wamkit's run_episode, before the reset
            import torch

            torch.manual_seed(ep_seed)
            np.random.seed(ep_seed % (2**32))
        obs, info = self.env.reset(seed=ep_seed, options=options)
        self._digest = hashlib.sha1()
        self._record = {"task": self.task_name, "cell": self.cell, "episode": k, "seed": ep_seed,
                        "instruction": self.env.get_wrapper_attr("task_description"), "reset_seed": int(seed),
                        "wamkit_seed": self.wamkit_seed, "observation_sha1": observation_digest(obs), "steps": 0}
        return obs, info

    def step(self, action):
        if self._record is not None:
            self._digest.update(np.asarray(action, dtype=np.float32).tobytes())
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self._record is not None:
            self._record["steps"] += 1
            if terminated or truncated:
                self._finish(bool(info.get("is_success", False)))
        return obs, reward, terminated, truncated, info

    def _finish(self, success: bool) -> None:
        rec, self._record = self._record, None
        rec.update(success=success, actions_sha1=self._digest.hexdigest())
        if self.episodes_dir is not None:
            from wamkit.interop import write_text_atomic

            path = self.episodes_dir / rec["cell"] / rec["task"] / f"{rec['episode']:03d}.json"
            write_text_atomic(path, json.dumps(rec, indent=1) + "\n")


class LazySyncVectorEnv:
    """A ``SyncVectorEnv`` of ``WamkitSuiteEnv`` built when lerobot first uses it (lerobot-eval runs the
    tasks one after the other and closes each when done, so at most one task's sub-envs exist).

    It has no ``_ensure`` on purpose: lerobot-eval prefetches an env that has one from a background
    thread, and the sub-envs' EGL contexts must be created in the thread that renders."""

    def __init__(self, env_fns: Sequence[Any], observation_space: Any, action_space: Any,
                 metadata: dict[str, Any]) -> None:
        self._env_fns = list(env_fns)
        self._env: gym.vector.SyncVectorEnv | None = None
        self.num_envs = len(self._env_fns)
        self.observation_space = self.single_observation_space = observation_space
        self.action_space = self.single_action_space = action_space
        self.metadata = metadata

    @property
    def unwrapped(self):
        return self

    @property
    def env(self) -> gym.vector.SyncVectorEnv:
        if self._env is None:
            self._env = _sync(self._env_fns)
        return self._env

    def reset(self, **kwargs):
        return self.env.reset(**kwargs)

    def step(self, actions):
        return self.env.step(actions)

    def call(self, name: str, *args, **kwargs):
        return self.env.call(name, *args, **kwargs)

    def get_attr(self, name: str):
        return self.env.get_attr(name)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
            self._env = None


def _sync(fns: Sequence[Any]) -> gym.vector.SyncVectorEnv:
    from lerobot.envs.utils import freeze_after_episode_end

    return gym.vector.SyncVectorEnv([freeze_after_episode_end(f) for f in fns],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


def make_vector_envs(tasks: Sequence[str], n_envs: int, use_async: bool,
                     env_kwargs: dict[str, Any]) -> dict[str, dict[int, Any]]:
    """``{task: {0: vector env of n_envs WamkitSuiteEnv}}``, lerobot's ``create_envs`` layout.

    Each sub-env freezes once its episode ends (lerobot's ``FreezeAfterEpisodeEnd``: the rollout
    keeps stepping a finished sub-env until the whole batch is done; frozen, it does no simulator
    work and records nothing more). Async (``n_envs`` > 1): lerobot's lazy forkserver
    ``AsyncVectorEnv`` (worker processes start when the task's turn comes); otherwise a
    ``SyncVectorEnv`` in this process, the first task's built now (its spaces serve the others) and
    the others' when their turn comes (:class:`LazySyncVectorEnv`). ``env_kwargs["seed_noise"]``
    holds only for a single sub-env (the noise rule of the module doc)."""
    from lerobot.envs.utils import _LazyAsyncVectorEnv

    env_kwargs = {**env_kwargs, "seed_noise": bool(env_kwargs.get("seed_noise")) and n_envs == 1}
    out: dict[str, dict[int, Any]] = {}
    spaces: tuple[Any, Any, Any] | None = None
    for task in tasks:
        fns = [functools.partial(WamkitSuiteEnv, task, **env_kwargs) for _ in range(n_envs)]
        if use_async and n_envs > 1:
            vec = _LazyAsyncVectorEnv(fns, *(spaces or (None, None, None)))
            spaces = spaces or (vec.observation_space, vec.action_space, vec.metadata)
        elif spaces is None:
            vec = _sync(fns)
            spaces = (vec.single_observation_space, vec.single_action_space, vec.metadata)
        else:
            vec = LazySyncVectorEnv(fns, *spaces)
        out[task] = {0: vec}
    return out
