#!/usr/bin/env python
"""How far a shift moves a policy's actions, at the very same states: the per-axis reason behind
the robustness table (issue 30).

    .venv/bin/python benchmarks/shift_probe.py --env libero \\
        fast-wam=runs/results-libero/fast-wam-x4-s0 mt-wam=runs/results-libero/mt-wam-x4-s0 \\
        dp=runs/results-libero/peers/diffusion-sample-x4/checkpoints/last/pretrained_model \\
        [--tasks ...] [--episodes 1] [--first-episode 10] [--cells camera-3 lighting-3 ...] [--out FILE]

Closed-loop success under a shift mixes two things: how much the shift changes what the policy does,
and how much a changed action costs on the task. This probe measures the first alone. For each
task and episode the simulator's scripted expert is rolled out once on the clean scene and its
actions recorded; then, for the clean scene again and for every **render-only** cell (camera,
lighting, background, pixel noise, the paraphrased instruction: the states stay those of the clean
run, checked at every step), the same actions are replayed and every policy acts on each
observation (``reset()``, then ``act(obs)`` at every step, its noise from its own generator seeded
by the episode). Per policy and cell, over every step of every episode:

* **shift**: mean |a_cell − a_clean| over the action dimensions (dataset units), the same noise;
* **floor**: the same between two clean passes with different noise — the policy's own spread,
  which a shift must exceed to mean anything (``shift / floor``: 1 = the shift changes nothing);
* **error**: mean |a_cell − a_expert|, the teacher-forced open-loop error.

The ``blank`` pass (not a perturbation) shows every policy black images at the same states: how
much its actions depend on the images at all. A policy whose actions do not move there is blind,
and its "robustness" to a render shift says nothing.

Robot init and layout move the states, so they have no "same state" pass and are not probed.
Every policy must read the same cameras at the same size (the probe renders once for all).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from wamkit.runtime.threads import bound_spinning

bound_spinning()  # before torch loads, as the `wamkit` command does
import torch  # noqa: E402

RENDER_AXES = ("camera", "lighting", "background", "noise", "language")
BLANK = "blank"  # not a perturbation: every image black, at the same states (image dependence)
STATE_TOL = 1e-6  # environment-state difference above which a cell is not at the clean run's states


def _policies(specs: list[str], env: str) -> dict[str, Any]:
    from wamkit.runtime.eval.harness import build_policy, detect_kind
    from wamkit.runtime.eval.spec import PolicySpec

    out = {}
    for s in specs:
        name, sep, path = s.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"shift_probe: policy {s!r}: expected NAME=PATH (a wamkit run or a lerobot checkpoint)")
        out[name] = build_policy(PolicySpec(kind=detect_kind(path), path=path), env=env)
    views = {n: (tuple(p.cameras), tuple(p.image_size)) for n, p in out.items()}
    if len(set(views.values())) > 1:
        raise SystemExit(f"shift_probe: the policies read different cameras or sizes: {views}")
    return out


class _Streams:
    """One torch generator state per policy, so a policy's noise does not depend on the others'."""

    def __init__(self, names: list[str], seed: int) -> None:
        self.states = {}
        for i, n in enumerate(names):
            torch.manual_seed(seed * 1000 + i)
            self.states[n] = torch.get_rng_state()

    def act(self, name: str, policy: Any, obs: Any) -> np.ndarray:
        torch.set_rng_state(self.states[name])
        a = np.asarray(policy.act(obs), dtype=np.float64).reshape(-1)
        self.states[name] = torch.get_rng_state()
        return a


def _blanked(obs: Any) -> dict[str, Any]:
    """``obs`` with every camera image black (the ``blank`` pass: how much the actions need the images)."""
    out = {k: obs[k] for k in obs}
    for k in out:
        if k.startswith("observation.images."):
            out[k] = np.zeros_like(np.asarray(out[k]))
    return out


def expert_rollout(env: Any, expert: Any, seed: int, episode: int, max_steps: int) -> tuple[list, list]:
    """The expert's actions on the clean scene and the environment state before each."""
    from wamkit.runtime.eval.perturb import Perturbation

    env.perturbation = Perturbation()
    obs = env.reset(seed, episode)
    expert.reset()
    actions, states = [], []
    for _ in range(max_steps):
        states.append(np.asarray(obs["observation.environment_state"], dtype=np.float64).copy())
        a = np.asarray(expert.act(obs), dtype=np.float64).reshape(-1)
        actions.append(a)
        obs, success, done = env.step(a)
        if success or done:
            break
    return actions, states


def replay(env: Any, cell: str, seed: int, episode: int, actions: list, states: list, policies: dict[str, Any],
           noise_seed: int) -> tuple[dict[str, np.ndarray], float]:
    """Every policy's action at each of the recorded states under ``cell`` ([T, A] each), and the
    largest environment-state difference from the clean run."""
    from wamkit.runtime.eval.perturb import Perturbation

    env.perturbation = Perturbation.parse("clean" if cell == BLANK else cell)
    obs = env.reset(seed, episode)
    for p in policies.values():
        if getattr(p, "seed", None) is not None:  # a lerobot peer draws from its own seeded generator
            p.seed = noise_seed
        p.reset()
    streams = _Streams(list(policies), noise_seed)
    out: dict[str, list] = {n: [] for n in policies}
    drift = 0.0
    for t, a in enumerate(actions):
        s = np.asarray(obs["observation.environment_state"], dtype=np.float64)
        drift = max(drift, float(np.abs(s - states[t]).max()))
        seen = _blanked(obs) if cell == BLANK else obs
        for n, p in policies.items():
            out[n].append(streams.act(n, p, seen))
        obs, _, _ = env.step(a)
    return {n: np.stack(v) for n, v in out.items()}, drift


def probe(env_name: str, policies: dict[str, Any], tasks: list[str], episodes: int, first: int,
          cells: list[str], seed: int = 0, max_steps: int | None = None, log=print,
          partial=None) -> dict[str, Any]:
    """The summary over every episode (``partial``: called with the summary so far after each one)."""
    from wamkit.core.registry import simulator
    from wamkit.runtime.eval.spec import episode_seed

    sim = simulator(env_name)
    any_p = next(iter(policies.values()))
    acc: dict[tuple[str, str], dict[str, list]] = {}
    drifts: dict[str, float] = {}
    done: list[str] = []  # the episodes in the summary
    for task in tasks:
        limit = max_steps or sim.task_max_steps(task)
        env = sim.make(task, image_size=tuple(any_p.image_size), cameras=tuple(any_p.cameras), max_steps=limit)
        expert = sim.expert(task)
        try:
            for k in range(first, first + episodes):
                es = episode_seed(seed, task, k)
                t0 = time.perf_counter()
                actions, states = expert_rollout(env, expert, es, k, limit)
                ref = np.stack(actions)
                clean, d0 = replay(env, "clean", es, k, actions, states, policies, es)
                floor, d1 = replay(env, "clean", es, k, actions, states, policies, es + 1)
                drifts["clean"] = max(drifts.get("clean", 0.0), d0, d1)
                runs = {"floor": floor}
                log(f"{task} episode {k}: expert {len(actions)} steps, clean passes {time.perf_counter() - t0:.0f} s")
                for cell in cells:
                    runs[cell], d = replay(env, cell, es, k, actions, states, policies, es)
                    drifts[cell] = max(drifts.get(cell, 0.0), d)
                    log(f"{task} episode {k}: {cell} {time.perf_counter() - t0:.0f} s")
                for cell, acts in runs.items():
                    for n, a in acts.items():
                        r = acc.setdefault((n, cell), {"shift": [], "error": []})
                        r["shift"].append(np.abs(a - clean[n]).mean(axis=1))
                        r["error"].append(np.abs(a - ref).mean(axis=1))
                for n in policies:
                    acc.setdefault((n, "clean"), {"shift": [], "error": []})["error"].append(np.abs(clean[n] - ref).mean(axis=1))
                log(f"{task} episode {k}: {len(actions)} steps, {len(runs) + 1} passes, {time.perf_counter() - t0:.0f} s")
                done.append(f"{task}#{k}")
                if partial is not None:
                    partial(_summary(env_name, tasks, episodes, first, seed, cells, acc, drifts, done))
        finally:
            env.close()
    return _summary(env_name, tasks, episodes, first, seed, cells, acc, drifts, done)


def _summary(env_name, tasks, episodes, first, seed, cells, acc, drifts, done) -> dict[str, Any]:
    rows: dict[str, dict] = {}
    for (n, cell), r in acc.items():
        rows.setdefault(n, {})[cell] = {k: round(float(np.concatenate(v).mean()), 5) for k, v in r.items() if v}
    for n, r in rows.items():
        fl = r["floor"]["shift"]
        for cell in cells:
            r[cell]["shift_over_floor"] = round(r[cell]["shift"] / fl, 3) if fl > 0 else None
    return {"env": env_name, "tasks": tasks, "episodes": episodes, "first_episode": first, "seed": seed,
            "cells": cells, "done": list(done), "state_drift": {c: float(f"{v:.3g}") for c, v in drifts.items()},
            "same_states": {c: v <= STATE_TOL for c, v in drifts.items()}, "policies": rows,
            "date": time.strftime("%Y-%m-%d")}


def markdown(res: dict[str, Any]) -> str:
    cells = res["cells"]
    lines = ["Per cell: shift (× floor) / error; mean |Δa| over the action dimensions, dataset units.", "",
             "| policy | floor (own noise) | clean error | " + " | ".join(cells) + " |",
             "|---|---|---|" + "---|" * len(cells)]
    for n, r in res["policies"].items():
        cols = [f"{r[c]['shift']:.4f} ({r[c]['shift_over_floor']:.2f}×) / {r[c]['error']:.4f}"
                if r[c].get("shift_over_floor") is not None else f"{r[c]['shift']:.4f} / {r[c]['error']:.4f}"
                for c in cells]
        lines.append(f"| {n} | {r['floor']['shift']:.4f} | {r['clean']['error']:.4f} | " + " | ".join(cols) + " |")
    off = [c for c, ok in res["same_states"].items() if not ok]
    note = f"\n\nNot at the clean run's states (drift > {STATE_TOL}): {', '.join(off)}." if off else ""
    return "\n".join(lines) + note + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policies", nargs="+", metavar="NAME=PATH")
    ap.add_argument("--env", default="metaworld")
    ap.add_argument("--tasks", nargs="+", help="default: the simulator's default tasks")
    ap.add_argument("--episodes", type=int, default=1, help="episodes a task")
    ap.add_argument("--first-episode", type=int, default=0)
    ap.add_argument("--max-steps", type=int, help="default: the simulator's limit for the task")
    ap.add_argument("--cells", nargs="+", default=[*(f"{a}-3" for a in RENDER_AXES), BLANK])
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: wamkit's policy)")
    ap.add_argument("--out", type=Path, help="write the JSON here (and the table beside it, .md)")
    a = ap.parse_args(argv)
    bad = [c for c in a.cells if c != BLANK and c.rpartition("-")[0] not in RENDER_AXES]
    if bad:
        ap.error(f"--cells {bad}: only render-only axes keep the clean run's states ({', '.join(RENDER_AXES)}; "
                 f"or {BLANK}: every image black)")
    from wamkit.core.registry import simulator
    from wamkit.runtime.threads import configure

    configure(a.threads or None)
    tasks = a.tasks or list(simulator(a.env).default_tasks)
    def write(res: dict[str, Any]) -> None:
        if a.out:
            a.out.parent.mkdir(parents=True, exist_ok=True)
            a.out.write_text(json.dumps(res, indent=2) + "\n")
            a.out.with_suffix(".md").write_text(markdown(res))

    res = probe(a.env, _policies(a.policies, a.env), tasks, a.episodes, a.first_episode, a.cells,
                max_steps=a.max_steps, log=lambda m: print(m, flush=True), partial=write)
    write(res)
    print(markdown(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
