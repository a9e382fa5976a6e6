"""The simulator interface: what an env plugin gives ``wamkit eval --env <name>``.

A :class:`Simulator` is a registered class (hook ``register_simulators``) that says whether it
can run here, which tasks exist, and builds one :class:`SimEnv` per scene. The harness drives a
``SimEnv`` through ``reset(seed)`` / ``step(action)`` and reads observations in the policy
protocol's layout (one step, no batch dimension):

=================================  ===============  =========================================
key                                value            content
=================================  ===============  =========================================
``observation.images.<camera>``    uint8 [H, W, 3]  RGB render, the right way up (as recorded)
``observation.state``              float32 [S]      proprioception, same units as the dataset
``task``                           str              the instruction
=================================  ===============  =========================================

A simulator may add keys (``observation.environment_state`` for its scripted expert). Everything
an episode does is a function of its seed (and, where the simulator is ``perturbable``, of the
perturbation the harness sets): the contract suite resets twice with one seed and compares.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, Sequence

import numpy as np


class SimEnv(ABC):
    """One simulated scene. ``instruction`` is the current episode's task text."""

    instruction: str = ""
    perturbation: Any = None
    """Set by the harness before ``reset`` when the simulator is ``perturbable`` (a
    ``wamkit.runtime.eval.perturb.Perturbation``; its clean value means none)."""
    reward: float | None = None
    """A dense reward after the last step, where the simulator has one (its best per episode is
    recorded as ``max_reward``); None: none."""

    @abstractmethod
    def reset(self, seed: int, episode: int = 0) -> dict[str, Any]:
        """Start episode ``episode`` (its index in the evaluation): goal, start state and perturbation
        draws follow from ``seed``; a simulator with a fixed list of start states (LIBERO's official
        init states) starts episode k from state k."""

    @abstractmethod
    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool]:
        """Apply one action ``float32 [A]``: ``(observation, success, done)``; ``done``: the
        episode cannot go on (terminated, truncated or out of steps)."""

    def renders(self) -> int | None:
        """Camera images rendered since the env was built (None: not counted)."""
        return None

    def close(self) -> None:
        """Release the renderer and the simulation."""


class Simulator(ABC):
    """A simulated benchmark: availability, tasks and a factory of :class:`SimEnv`.

    Class attributes declare what the harness needs before building anything: ``name`` (the
    ``--env`` value), ``default_tasks`` (at least one; what ``wamkit eval`` runs without
    ``--tasks``), ``action_dim``, ``max_steps`` (its episode limit), ``lockstep`` (several
    envs may run interleaved in one process: their randomness is their own, seeded at each reset)
    and ``perturbable`` (it accepts wamkit's robustness cells: camera, lighting, robot init...).
    """

    kind: ClassVar[str] = "simulator"
    name: ClassVar[str] = ""
    default_tasks: ClassVar[tuple[str, ...]] = ()
    action_dim: ClassVar[int] = 0
    """A: width of one action (the harness refuses a policy whose actions have another)."""
    max_steps: ClassVar[int] = 200
    lockstep: ClassVar[bool] = True
    perturbable: ClassVar[bool] = False
    image_size: ClassVar[tuple[int, int]] = (64, 64)
    """(H, W) the contract checks render at (an evaluation renders at its policy's ``image_size``)."""

    @classmethod
    def check(cls) -> None:
        """Raise ``ValueError`` saying what to install when this simulator cannot run here."""

    @classmethod
    def check_tasks(cls, tasks: Sequence[str]) -> None:
        """Raise ``ValueError`` naming the tasks that do not exist (and the allowed ones)."""
        bad = [t for t in tasks if cls.default_tasks and t not in cls.default_tasks]
        if bad:
            raise ValueError(f"unknown {cls.name} task(s) {', '.join(map(repr, bad))} "
                             f"(allowed: {', '.join(cls.default_tasks)})")

    @classmethod
    @abstractmethod
    def make(cls, task: str, *, image_size: Sequence[int], cameras: Sequence[str], max_steps: int,
             lazy: bool = True) -> SimEnv:
        """An env of ``task`` rendering ``cameras`` (policy camera keys, ``observation.images.<key>``;
        empty: the simulator's own) at ``image_size`` (H, W). ``lazy``: render a camera when its
        image is first read (the same episodes, fewer renders), where the simulator can."""

    @classmethod
    def task_max_steps(cls, task: str) -> int:
        """The episode limit of ``task`` when the user gives none (default: ``max_steps``; LIBERO's
        differs per suite)."""
        return cls.max_steps

    @classmethod
    def render_identity(cls) -> dict[str, Any]:
        """What this simulator's frames depend on besides the task, the episode and the image size
        (e.g. which assets it renders), as JSON: an evaluation records it in its manifest and
        refuses to resume under another. Default: nothing."""
        return {}

    @classmethod
    def expert(cls, task: str) -> Any:
        """A scripted policy for ``task``, an oracle for ``--checkpoint expert``, following the policy
        protocol (``wamkit.runtime.eval.protocol.Policy``: ``name``, ``cameras``, ``image_size``,
        ``replan_ms``, ``reset()``, ``act(obs)``); raise ``ValueError`` when there is none."""
        raise ValueError(f"simulator {cls.name!r} has no scripted expert")

    @classmethod
    def summary(cls) -> str:
        """First line of the class docstring."""
        return (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
