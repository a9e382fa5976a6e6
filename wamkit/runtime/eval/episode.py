"""Rollouts: one episode at a time (:func:`run_episode`, any policy), or several in lockstep
(:func:`run_lockstep`, a policy with ``plan_many``) so their re-plans share one batched call.

Lockstep: up to ``slots`` episodes step together, one env each. At every tick the episodes
whose action queue is empty are re-planned in one :meth:`WamPolicy.plan_many` call, then every
episode takes one step. A finished episode's slot is refilled only at a tick where the running
episodes re-plan, so they all stay in phase and re-plan in the same call.

Reproducibility: episode ``k`` draws its noise from a generator seeded with its seed, in the
same order as :func:`run_episode` draws from torch's global generator after
``torch.manual_seed(seed)``, and every call runs at batch ``slots`` (padded): an episode's
actions are bit-equal whichever episodes share its calls (so whichever worker ran it), and
equal to its one-at-a-time rollout up to float rounding (1e-7 on a chunk; the action digests
differ between batch sizes). Envs must keep their randomness to themselves (seeded per reset,
no global RNG), which a simulator declares with ``lockstep`` (:class:`wamkit.core.simulators.Simulator`).

A record (one JSON file per episode, :mod:`wamkit.runtime.eval.harness`): task, cell, episode,
seed, instruction, success, steps, ``actions_sha1``, ``wall_s`` and ``latency_ms`` — per step,
the time the episode waited for its action (``act_*``); per re-plan, the wall time of the call
(``replan_mean``; in lockstep shared by the batch, whose mean size is ``batch_mean``).
"""

from __future__ import annotations

import hashlib
import time
from typing import Any, Callable

import numpy as np

from wamkit.runtime.eval.protocol import PolicyError

Done = Callable[[dict[str, Any], dict[str, Any], list[np.ndarray]], None]  # (job, record, frames)


class _Rollout:
    """One running episode: its env, observation, timings and (when recorded) frames."""

    def __init__(self, job: dict[str, Any], env, policy_name: str, record: bool) -> None:
        self.job, self.env, self.name, self.record = job, env, policy_name, record
        self.t_start = time.perf_counter()
        ep, seed = job["episode"], job["seed"]
        self.renders0 = env.renders()  # a SimEnv (wamkit.core.simulators)
        self.obs = env.reset(seed, ep)
        self.cams = sorted(k for k in self.obs if k.startswith("observation.images."))
        self.frames: list[np.ndarray] = []
        self.act_ms: list[float] = []
        self.replan_ms: list[float] = []
        self.batches: list[int] = []
        self.digest = hashlib.sha1()
        self.success, self.over, self.steps, self.best = False, False, 0, float("-inf")
        self._snap()

    def _snap(self) -> None:
        if self.record:
            self.frames.append(np.concatenate([self.obs[k] for k in self.cams], axis=1))

    def step(self, action, waited_ms: float, max_steps: int) -> None:
        """Execute ``action`` (``waited_ms``: what the policy took to give it)."""
        self.steps += 1
        self.act_ms.append(waited_ms)
        j = self.job
        width = j.get("action_dim")  # the simulator's declared action width (None: not checked)
        if width is not None and np.shape(action) != (width,):
            raise PolicyError(f"policy {self.name!r} returned an action of shape {list(np.shape(action))} at step "
                              f"{self.steps} of {j['task']} episode {j['episode']}; this simulator takes [{width}]")
        if not np.isfinite(np.asarray(action, dtype=np.float64)).all():
            raise PolicyError(f"policy {self.name!r} returned a non-finite action at step {self.steps} of "
                              f"{j['task']} episode {j['episode']} ({j['cell']}): {np.asarray(action).tolist()}")
        self.digest.update(np.asarray(action, dtype=np.float32).tobytes())
        out = self.env.step(action)
        if not (isinstance(out, tuple) and len(out) == 3):
            raise PolicyError(f"env {type(self.env).__name__}.step of {j['task']} (--env simulator) returned "
                              f"{type(out).__name__}{f' of {len(out)}' if isinstance(out, tuple) else ''} at step "
                              f"{self.steps}; a SimEnv's step gives (observation, success, done)")
        self.obs, self.success, done = out
        if self.env.reward is not None:  # envs with a dense reward (Push-T)
            self.best = max(self.best, float(self.env.reward))
        self._snap()
        self.over = bool(self.success or done or self.steps >= max_steps)

    def result(self) -> tuple[dict[str, Any], list[np.ndarray]]:
        j, act = self.job, self.act_ms
        rec = {
            "task": j["task"], "cell": j["cell"], "episode": j["episode"], "seed": j["seed"],
            "instruction": self.env.instruction, "success": bool(self.success), "steps": self.steps,
            "actions_sha1": self.digest.hexdigest(), "wall_s": round(time.perf_counter() - self.t_start, 3),
            "latency_ms": {"act_mean": float(np.mean(act)), "act_p50": float(np.percentile(act, 50)),
                           "act_p95": float(np.percentile(act, 95)),
                           "replan_mean": float(np.mean(self.replan_ms)) if self.replan_ms else None,
                           "replans": len(self.replan_ms)},
        }
        if self.batches:
            rec["latency_ms"]["batch_mean"] = round(float(np.mean(self.batches)), 3)
        if self.best > float("-inf"):
            rec["max_reward"] = round(self.best, 6)
        renders = self.env.renders()
        if renders is not None:  # images rendered in this episode (lazy observations render what is read)
            rec["renders"] = renders - self.renders0
        return rec, self.frames


def run_episode(policy, env, task: str, cell: str, episode: int, seed: int, max_steps: int,
                record: bool, action_dim: int | None = None) -> tuple[dict[str, Any], list[np.ndarray]]:
    """One rollout of any policy (``act`` per step, noise from torch's global generator seeded with
    ``seed``); returns its record and (when ``record``) the frames, cameras side by side.
    ``action_dim``: the simulator's action width (an action of another shape is a ``PolicyError``)."""
    import torch

    torch.manual_seed(seed)
    np.random.seed(seed % (2**32))
    job = {"task": task, "cell": cell, "episode": episode, "seed": seed, "action_dim": action_dim}
    roll = _Rollout(job, env, policy.name, record)
    policy.reset()
    policy.replan_ms.clear()
    while not roll.over:
        t0 = time.perf_counter()
        action = policy.act(roll.obs)
        roll.step(action, (time.perf_counter() - t0) * 1000, max_steps)
    roll.replan_ms = list(policy.replan_ms)
    return roll.result()


def run_lockstep(policy, next_job: Callable[[], dict[str, Any] | None], env_for: Callable[[dict], Any],
                 release: Callable[[dict, Any], None], slots: int, max_steps: int, done: Done,
                 current: list | None = None, check: Callable[[], None] | None = None,
                 pad_to: int | None = None) -> None:
    """Run every job ``next_job()`` gives (None: no more) in lockstep, ``slots`` at a time.

    ``env_for(job)`` gives an env set to the job's cell; ``release(job, env)`` takes it back
    (also for the episodes running when an exception leaves); ``done(job, record, frames)`` is
    called as each episode ends; ``check()`` runs every tick (it may raise to stop). ``current``
    (a list) is kept holding the jobs of the operation under way, so a caller can name the
    episodes an exception hit. Every re-plan runs at batch ``pad_to`` (default ``slots``;
    padded), so an episode's actions do not depend on which episodes shared its calls."""
    import torch

    from wamkit.runtime.eval.policy import ActionQueue

    running: list[tuple[_Rollout, ActionQueue, torch.Generator]] = []
    current = current if current is not None else []
    more = True
    try:
        while True:
            if check is not None:
                check()
            # refill only where the running episodes re-plan (all are in phase), or when none runs
            if more and len(running) < slots and (not running or running[0][1].needs_plan()):
                while len(running) < slots:
                    job = next_job()
                    if job is None:
                        more = False
                        break
                    current[:] = [job]
                    env = env_for(job)
                    try:
                        roll = _Rollout(job, env, policy.name, job.get("record", False))
                    except BaseException:
                        release(job, env)
                        raise
                    running.append((roll, ActionQueue(policy.replan, policy.ensemble),
                                    torch.Generator().manual_seed(int(job["seed"]))))
            if not running:
                return
            need = [(r, q, g) for r, q, g in running if q.needs_plan()]
            waited = {}
            if need:
                current[:] = [r.job for r, _, _ in need]
                t0 = time.perf_counter()
                chunks = policy.plan_many([r.obs for r, _, _ in need], [g for _, _, g in need], pad_to=pad_to or slots)
                ms = (time.perf_counter() - t0) * 1000
                for (r, q, _), chunk in zip(need, chunks):
                    q.add(chunk)
                    r.replan_ms.append(ms)
                    r.batches.append(len(need))
                    waited[id(r)] = ms
            for item in list(running):
                r, q, _ = item
                current[:] = [r.job]
                t0 = time.perf_counter()
                action = q.pop()
                r.step(action, waited.get(id(r), 0.0) + (time.perf_counter() - t0) * 1000, max_steps)
                if r.over:
                    running.remove(item)
                    release(r.job, r.env)
                    done(r.job, *r.result())
    finally:
        for r, _, _ in running:  # an exception (or a stop) left these mid-episode
            release(r.job, r.env)
