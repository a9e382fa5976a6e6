"""Scripted-expert rollouts for the demo dataset, run ahead in worker processes and handed back
in attempt order, so a parallel build writes exactly the episodes a serial one writes.

A rollout is a pure function of (task, MT1 seed, episode seed) (:class:`TaskSim`: the goal
variation and the reset come from the episode seed, the expert and the simulator are
deterministic), so attempts can run in any process and in any order; :meth:`RolloutPool.run`
keeps up to ``2 × workers`` attempts in flight, no more of a task than it still needs (the rest of
the window runs the next task's first attempts), and yields them task by task in attempt order.
With ``workers=0`` everything runs in this process, one attempt at a time.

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
        while len(_SIMS) >= 2:  # builds go task by task, a worker at most one task ahead: keep two
            _SIMS.pop(next(iter(_SIMS))).close()  # simulators (and GL contexts), the oldest goes
        with quiet():
            _SIMS[key] = TaskSim(task, seed, image_size, cameras, depth)
    else:
        _SIMS[key] = _SIMS.pop(key)  # the most recently used last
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

    def run(self, plan: Sequence[tuple[str, Iterator[int]]], wanted: int) -> Iterator[tuple[int, int, Any]]:
        """``(task index, episode seed, frames or None)`` of every attempt the build reads, task by task
        (``plan``: each task with its attempts' episode seeds, in order), each task's in attempt order;
        a task's attempts stop after ``wanted`` successes or when its seeds run out.

        At most ``2 × workers`` attempts are in flight, and never more of a task than it still needs
        episodes: the window's rest goes to the next task, so workers neither run attempts the build
        drops nor wait at a task switch. A failure yields one more attempt of its task.
        """
        if self.pool is None:
            for ti, (task, seeds) in enumerate(plan):
                kept = 0
                for s in seeds:
                    if kept >= wanted:
                        break
                    frames = _rollout(*self._args(task, s))
                    kept += frames is not None
                    yield ti, s, frames
            return
        queues = [collections.deque() for _ in plan]  # each task's attempts in flight, in order
        kept, exhausted = [0] * len(plan), [False] * len(plan)
        window, y = 2 * self.workers, 0  # y: the task being read

        def submit() -> None:
            flying = sum(len(q) for q in queues)
            for j in range(y, min(y + 2, len(plan))):  # this task and the next (a worker's two simulators)
                task, seeds = plan[j]
                while flying < window and not exhausted[j] and len(queues[j]) < wanted - kept[j]:
                    s = next(seeds, None)
                    if s is None:
                        exhausted[j] = True
                        break
                    queues[j].append((s, self.pool.submit(_rollout, *self._args(task, s))))
                    flying += 1
                if flying >= window:
                    return

        try:
            while y < len(plan):
                submit()
                if not queues[y]:  # seeds run out (or nothing wanted)
                    y += 1
                    continue
                s, fut = queues[y].popleft()
                frames = fut.result()
                kept[y] += frames is not None
                yield y, s, frames
                if kept[y] >= wanted:
                    y += 1
        finally:
            for q in queues:
                for _, fut in q:
                    fut.cancel()

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        for sim in _SIMS.values():
            sim.close()
        _SIMS.clear()
