"""LIBERO's frame cost with LIBERO's own and with simplified visual meshes, and a whole episode's
cost split into physics, rendering and policy.

    taskset -c 0 .venv/bin/python benchmarks/libero_render.py [--tasks 0 1 2] [--size 128]
        [--steps 280] [--checkpoint RUN] [--out FILE.json]

Frames: for each LIBERO-Object task, one env with ``meshes="full"`` and one with
``meshes="simplified"`` (:mod:`wamkit.runtime.eval.libero_lod`), both reset to init state 0 — the
same physics, so the same state — then each camera rendered 10 times: the median milliseconds, the
faces drawn, and the mean absolute pixel difference between the two (grey levels of 255). The
simplification itself is timed once with an empty mesh cache (cold) and once from the cache.

Episode: ``libero_object/0`` driven ``--steps`` steps by the scripted expert (on past its success),
both cameras read after every step (the worst case: a policy or a video that looks at every step);
physics = ``env.step``, render = reading the two images, policy = the expert's ``act`` — or, with
``--checkpoint``, a wamkit policy's ``act`` (its replans) on the same observations.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from wamkit.runtime.eval.libero import make_libero_env
from wamkit.runtime.eval.libero_expert import PickPlaceExpert

CAMS = ("observation.images.image", "observation.images.image2")


def frame_ms(env, key: str, n: int = 10) -> float:
    src = {f"observation.images.{dst}": src for src, dst in env.cameras.items()}[key]
    env._render(src)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        env._render(src)
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def frames(task: int, size: int) -> dict:
    envs, build = {}, {}
    for mode in ("full", "simplified"):
        t0 = time.perf_counter()
        envs[mode] = make_libero_env("libero_object", task, (size, size), lazy=True, meshes=mode)
        build[mode] = time.perf_counter() - t0
    try:
        obs = {m: e.reset(0, 0) for m, e in envs.items()}
        row = {"task": task, "build_s": {m: round(v, 2) for m, v in build.items()},
               "simplify_s": round(envs["simplified"].mesh_report.seconds, 2),
               "faces": {"full": envs["simplified"].mesh_report.faces_before,
                         "simplified": envs["simplified"].mesh_report.faces_after}}
        for key in CAMS:
            a = np.asarray(obs["full"][key], np.int16)
            b = np.asarray(obs["simplified"][key], np.int16)
            row[key.rsplit(".", 1)[1]] = {"full_ms": round(frame_ms(envs["full"], key), 1),
                                          "simplified_ms": round(frame_ms(envs["simplified"], key), 1),
                                          "pixel_diff": round(float(np.abs(a - b).mean()), 2)}
        return row
    finally:
        for e in envs.values():
            e.close()


def episode(size: int, steps: int, mode: str, checkpoint: str | None) -> dict:
    env = make_libero_env("libero_object", 0, (size, size), lazy=True, meshes=mode, max_steps=steps)
    if checkpoint:
        from wamkit.runtime.eval.policy import WamPolicy

        policy = WamPolicy(checkpoint)
        policy.image_sizes = {c: (size, size) for c in policy.cameras}
    else:
        policy = PickPlaceExpert()
    t = {"physics": 0.0, "render": 0.0, "policy": 0.0}
    try:
        policy.reset()
        obs = env.reset(0, 0)
        success = False
        for _ in range(steps):
            t0 = time.perf_counter()
            for key in CAMS:
                obs[key]
            t1 = time.perf_counter()
            action = policy.act(obs)
            t2 = time.perf_counter()
            obs, ok, _ = env.step(action)
            t3 = time.perf_counter()
            t["render"] += t1 - t0
            t["policy"] += t2 - t1
            t["physics"] += t3 - t2
            success = success or ok
        return {"meshes": mode, "steps": steps, "success": success, "renders": env.renders(),
                **{f"{k}_s": round(v, 2) for k, v in t.items()}, "total_s": round(sum(t.values()), 2)}
    finally:
        env.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--steps", type=int, default=280)
    ap.add_argument("--checkpoint", default=None, help="a wamkit run or checkpoint as the episode's policy")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"cores this process may use: {len(os.sched_getaffinity(0))}", file=sys.stderr)
    os.environ["WAMKIT_CACHE"] = cold = tempfile.mkdtemp(prefix="lod-cache-")  # the first build simplifies

    rows = []
    print("| task | faces full → simplified | build full / simplified (s) | agent view ms full → simpl. | "
          "wrist ms full → simpl. | pixel diff agent / wrist |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks:
        r = frames(task, args.size)
        rows.append(r)
        im, w = r["image"], r["image2"]
        print(f"| {task} | {r['faces']['full']:,} → {r['faces']['simplified']:,} | {r['build_s']['full']} / "
              f"{r['build_s']['simplified']} | {im['full_ms']} → {im['simplified_ms']} | {w['full_ms']} → "
              f"{w['simplified_ms']} | {im['pixel_diff']} / {w['pixel_diff']} |", flush=True)
    warm = frames(args.tasks[0], args.size)["simplify_s"]  # the cache now holds its meshes
    entries = sum(1 for _ in Path(cold).rglob("*.safetensors"))
    print(f"\nsimplifying task {args.tasks[0]}'s meshes: {rows[0]['simplify_s']} s cold, {warm} s from the cache "
          f"({entries} meshes cached; env build {rows[0]['build_s']['full']} s full, "
          f"{rows[0]['build_s']['simplified']} s simplified, cold)")
    med = {k: statistics.median(r[c][k] for r in rows for c in ("image", "image2"))
           for k in ("full_ms", "simplified_ms", "pixel_diff")}
    print(f"median frame over tasks and cameras: {med['full_ms']:.1f} → {med['simplified_ms']:.1f} ms; "
          f"median pixel difference {med['pixel_diff']:.2f} / 255")
    eps = [episode(args.size, args.steps, m, args.checkpoint) for m in ("full", "simplified")]
    print("\n| meshes | steps | total s | physics s | render s | policy s | frames rendered |")
    print("|---|---|---|---|---|---|---|")
    for e in eps:
        print(f"| {e['meshes']} | {e['steps']} | {e['total_s']} | {e['physics_s']} | {e['render_s']} | "
              f"{e['policy_s']} | {e['renders']} |")
    if args.out:
        Path(args.out).write_text(json.dumps({"frames": rows, "warm_build_s": warm, "median": med, "episodes": eps,
                                              "size": args.size, "checkpoint": args.checkpoint}, indent=1) + "\n")


if __name__ == "__main__":
    main()
