"""What an evaluation runs: the policy to build, the tasks, cells (clean + perturbations), episodes,
seeds and step budget; the seed of every episode."""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wamkit.runtime.eval.perturb import AXES, LEVELS, Perturbation

DEFAULT_TASKS = ("reach-v3", "push-v3", "button-press-topdown-v3", "drawer-open-v3", "door-open-v3")


class EvalError(RuntimeError):
    """An evaluation that cannot start or continue (wrong results dir, bad policy path)."""


@dataclass(frozen=True)
class PolicySpec:
    """How a worker builds the policy: ``kind`` wamkit | lerobot | expert, a path, options."""

    kind: str
    path: str = ""
    options: dict[str, Any] = field(default_factory=dict)


@dataclass
class EvalSpec:
    env: str = "metaworld"
    tasks: tuple[str, ...] = DEFAULT_TASKS
    episodes: int = 10
    first_episode: int = 0
    """Index of the first episode: episodes ``first_episode .. first_episode + episodes − 1`` (a
    simulator with fixed start states starts episode k from state k, so this holds out the states a
    dataset was recorded from)."""
    seed: int = 0
    max_steps: int | None = 200
    """Step limit of every episode; None: each task's own (``Simulator.task_max_steps``)."""
    cells: tuple[str, ...] = ("clean",)
    videos: int = 1
    """Episodes recorded as MP4 per (cell, task): the first ``videos`` episodes."""
    frames: dict[str, Any] | None = None
    """What the simulator's frames depend on (``Simulator.render_identity()``: LIBERO's meshes), set
    by the evaluation from the process that starts it; every worker's simulator must agree."""

    @property
    def indices(self) -> range:
        """The episode indices this spec runs."""
        return range(self.first_episode, self.first_episode + self.episodes)

    def key(self) -> dict[str, Any]:
        """What each episode's result depends on (compared on resume). Tasks, cells and the
        episode count only select episodes — seeds depend on (seed, task, k) alone — so a
        results dir can be extended with more of them."""
        key = {"env": self.env, "seed": self.seed, "max_steps": self.max_steps}
        if self.frames:  # absent for simulators whose frames depend on nothing else (older manifests stay valid)
            key["render"] = self.frames
        return key


def suite_cells(suite: str, axes: tuple[str, ...] = AXES, levels: tuple[int, ...] = LEVELS) -> tuple[str, ...]:
    """``standard``: the clean scene; ``robustness``: clean plus every axis at every level."""
    if suite == "standard":
        return ("clean",)
    if suite == "robustness":
        return ("clean",) + tuple(Perturbation(a, lv).label for a in axes for lv in levels)
    raise EvalError(f"unknown suite {suite!r} (allowed: standard, robustness)")


def episode_seed(seed: int, task: str, episode: int) -> int:
    """Seed of episode ``episode`` of ``task``: the same in every cell, independent of the task list."""
    return int(np.random.SeedSequence([seed, zlib.crc32(task.encode()), episode, 0xE7A1]).generate_state(1)[0])
