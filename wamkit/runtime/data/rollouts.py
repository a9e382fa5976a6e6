"""Scripted-expert rollouts for the demo dataset, run ahead in worker processes and handed back
in attempt order, so a parallel build writes exactly the episodes a serial one writes.

A rollout is a pure function of (task, MT1 seed, episode seed) (:class:`TaskSim`: the goal
variation and the reset come from the episode seed, the expert and the simulator are
deterministic), so attempts can run in any process and in any order; :meth:`RolloutPool.attempts`
keeps up to ``2 × workers`` of a task's attempts in flight and yields them in order, and the
builder stops it once the task has its episodes (attempts run past that are dropped). With
``workers=0`` everything runs in this process, one attempt at a time.

Measured (2-core machine, 5 tasks × 10 episodes at 64×64): see ``benchmarks/README.md``.
"""

from __future__ import annotations

import collections
from typing import Any, Iterator, Sequence

from wamkit.runtime.sim.metaworld import TaskSim, quiet

_SIMS: dict[tuple, TaskSim] = {}  # a worker's simulators, one per task and rendering set-up


def _sim(task: str, seed: int, image_size: Sequence[int], cameras: Sequence[str], depth: bool) -> TaskSim:
    key = (task, seed, tuple(image_size), tuple(cameras), depth)
    if key not in _SIMS:
        for old in list(_SIMS):  # builds go task by task: keep one simulator (and GL context) at a time
            _SIMS.pop(old).close()
        with quiet():
            _SIMS[key] = TaskSim(task, seed, image_size, cameras, depth)
    return _SIMS[key]


def _rollout(task: str, seed: int, image_size, cameras, depth: bool, ep_seed: int, max_steps: int,
             post_success_steps: int) -> list[dict[str, Any]] | None:
    with quiet():
        return _sim(task, seed, image_size, cameras, depth).rollout(ep_seed, max_steps, post_success_steps)


def _init_worker(owner: int) -> None:
    import warnings

    from wamkit.runtime.procs import watch_owner
    from wamkit.runtime.threads import single_threaded

    watch_owner(owner)  # a killed build leaves no worker behind
    warnings.filterwarnings("ignore")
    single_threaded()


class RolloutPool:
    """Rollouts of one build's tasks (``params``: the demo build's parameters), on ``workers``
    processes (0: in this process)."""

    def __init__(self, params: dict[str, Any], workers: int, post_success_steps: int) -> None:
        self.p, self.post = params, post_success_steps
        self.workers = max(0, int(workers))
        self.pool = None
        if self.workers:
            import multiprocessing as mp
            import os
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("forkserver"),
                                            initializer=_init_worker, initargs=(os.getpid(),))

    def _args(self, task: str, ep_seed: int) -> tuple:
        p = self.p
        return (task, p["seed"], p["image_size"], p["cameras"], p["depth"], ep_seed, p["max_steps"], self.post)

    def attempts(self, task: str, seeds: Iterator[int]) -> Iterator[tuple[int, list[dict[str, Any]] | None]]:
        """``(episode seed, frames or None)`` of each attempt of ``task`` in order (``seeds``: the
        attempts' episode seeds, in order); close the iterator when done."""
        if self.pool is None:
            for s in seeds:
                yield s, _rollout(*self._args(task, s))
            return
        pending: collections.deque = collections.deque()
        try:
            while True:
                while len(pending) < 2 * self.workers:
                    s = next(seeds, None)
                    if s is None:
                        break
                    pending.append((s, self.pool.submit(_rollout, *self._args(task, s))))
                if not pending:
                    return
                s, fut = pending.popleft()
                yield s, fut.result()
        finally:
            for _, fut in pending:
                fut.cancel()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        for sim in _SIMS.values():
            sim.close()
        _SIMS.clear()
