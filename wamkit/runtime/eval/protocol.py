"""The policy protocol the evaluation harness drives.

An **observation** is a plain dict in the layout of the training data (the LeRobot keys of the
demo dataset), one environment step, no batch dimension: the table of
:mod:`wamkit.core.simulators` (images uint8 ``[H, W, 3]``, ``observation.state`` float32 ``[S]``,
``task``), which every simulator's env gives.

``act`` returns one action ``float32 [A]`` in the dataset's (unnormalised) action units.
Chunking, re-planning and ensembling happen inside the policy; the harness only times
each call and steps the environment.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

Observation = dict[str, Any]


class PolicyError(RuntimeError):
    """A policy that cannot be loaded or cannot serve the given observation."""


@runtime_checkable
class Policy(Protocol):
    """What the harness needs from a policy."""

    name: str
    """Short label for tables (e.g. ``mt-wam``, ``act``)."""
    cameras: list[str]
    """Camera keys it reads (``observation.images.<key>``), e.g. ``["corner", "gripper"]``."""
    image_size: tuple[int, int]
    """(H, W) the harness renders each camera at: what the policy's training data recorded (a
    wamkit policy fits it to its model size itself, as training did)."""
    replan_ms: list[float]
    """Wall time (ms) of each call that ran the model (a re-plan); the harness clears it at each
    episode's start and reports its mean. Empty for a policy that never re-plans (a scripted one)."""

    def reset(self) -> None:
        """Forget the previous episode (queued actions, ensembles)."""

    def act(self, observation: Observation) -> np.ndarray:
        """One action ``float32 [A]`` for this step."""
