"""A LIBERO dataset recorded through lerobot's own API (``LeRobotDataset.create`` / ``add_frame`` /
``save_episode``) from the scripted expert (:mod:`wamkit.runtime.eval.libero_expert`), in lerobot's
LIBERO layout: ``observation.images.image`` (agent view) and ``observation.images.image2`` (eye in
hand), 8-d ``observation.state``, 7-d ``action``, the task's instruction per frame, 20 fps (LIBERO's
control rate) — so a training config for it takes lerobot's own LIBERO datasets unchanged.

Episode k of a task starts from official init state k (as ``wamkit eval --env libero`` does); only
successful rollouts are kept, each ending at its success. Written to a temp folder and renamed at
the end, with ``wamkit_libero.json`` (the parameters, and per episode its task, init state and
length) written last.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from wamkit.runtime.data.recorded import build_into, lerobot_writer
from wamkit.runtime.data.recorded import read_marker as _read_marker

REPO_ID = "wamkit/libero-scripted"
MARKER = "wamkit_libero.json"
FPS = 20
CAMERAS = ("image", "image2")


def features(image_size: Sequence[int]) -> dict[str, dict]:
    """The LeRobot feature spec (lerobot's LIBERO names and shapes)."""
    h, w = (int(x) for x in image_size)
    video = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    return {
        **{f"observation.images.{c}": dict(video) for c in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": [
            "eef_x", "eef_y", "eef_z", "eef_ax", "eef_ay", "eef_az", "finger_left", "finger_right"]},
        "action": {"dtype": "float32", "shape": (7,), "names": [
            "dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"]},
    }


def rollout(env: Any, expert: Any, seed: int, episode: int, max_steps: int) -> tuple[list[dict[str, Any]], bool]:
    """One expert episode from init state ``episode``: its frames (the observation before each action,
    both cameras read, so rendered) and success."""
    obs = env.reset(seed, episode)
    expert.reset()
    frames: list[dict[str, Any]] = []
    ok = False
    for _ in range(max_steps):
        action = expert.act(obs)
        frame = {f"observation.images.{c}": obs[f"observation.images.{c}"] for c in CAMERAS}
        frame.update({"observation.state": obs["observation.state"], "action": np.asarray(action, np.float32),
                      "task": obs["task"]})
        frames.append(frame)
        obs, ok, done = env.step(action)
        if ok or done:
            break
    return frames, ok


def read_marker(root: Path) -> dict[str, Any] | None:
    return _read_marker(root, MARKER)


def build_libero_dataset(out: Path, suite: str = "libero_object", tasks: Sequence[int] | None = None,
                         episodes: int = 5, image_size: Sequence[int] = (128, 128), max_steps: int | None = None,
                         *, first_episode: int = 0, overwrite: bool = False,
                         on_episode: Callable[[str, int, bool, int], None] | None = None) -> Path:
    """Record up to ``episodes`` successful expert episodes per task of ``suite`` (all its tasks, or
    ``tasks``) at ``out``: rollout k of a task starts from its init state k, ``episodes`` rollouts per
    task from init state ``first_episode`` on (a held-out set: the states evaluation starts from,
    e.g. 10 for ``wamkit eval --first-episode 10``; a failed one is not replaced, it is recorded in
    the marker). ``on_episode(task, k, success,
    frames)`` after each rollout. An existing ``out`` is refused unless ``overwrite`` and it is an
    earlier LIBERO build (its marker) or empty."""
    from wamkit.runtime.eval.libero import list_tasks, make_libero_env, suite_budget
    from wamkit.runtime.eval.libero_expert import PickPlaceExpert, covers, expert_coverage
    from wamkit.runtime.eval.libero_lod import render_identity
    from wamkit.runtime.eval.libero_tasks import _check_suite

    _check_suite(suite)  # an unknown suite is named as one (LiberoError)
    if not covers(suite):
        raise ValueError(f"no scripted LIBERO expert for suite {suite!r}: it covers {expert_coverage()}")
    n = len(list_tasks(suite))
    ids = list(range(n)) if tasks is None else [int(t) for t in tasks]
    out_of_range = [i for i in ids if not 0 <= i < n]
    if out_of_range:
        raise ValueError(f"--tasks {' '.join(map(str, out_of_range))}: {suite} has tasks 0..{n - 1}")
    frames_from = render_identity()  # which meshes the frames were rendered from (nothing: LIBERO's own)
    limit = int(max_steps or suite_budget(suite))
    t0 = time.perf_counter()

    def record(tmp: Path) -> dict[str, Any]:
        log: list[dict[str, Any]] = []
        with lerobot_writer(tmp, REPO_ID, FPS, features(image_size), "panda") as ds:
            for tid in ids:
                env = make_libero_env(suite, tid, image_size, lazy=True)
                try:
                    for k in range(first_episode, first_episode + episodes):
                        frames, ok = rollout(env, PickPlaceExpert(), k, k, limit)
                        log.append({"task": f"{suite}/{tid}", "init_state": k, "frames": len(frames), "success": ok})
                        if ok:
                            for f in frames:
                                ds.add_frame(f)
                            ds.save_episode(parallel_encoding=False)
                        if on_episode is not None:
                            on_episode(f"{suite}/{tid}", k, ok, len(frames))
                finally:
                    env.close()
            if not any(e["success"] for e in log):
                raise RuntimeError(f"libero dataset: no successful episode in {len(log)} rollouts")
        kept = [e for e in log if e["success"]]
        return {"repo_id": REPO_ID, "fps": FPS, "suite": suite, "episodes": len(kept), "attempts": len(log),
                "frames": sum(e["frames"] for e in kept), "params": {"tasks": ids, "episodes": episodes,
                "image_size": list(image_size), "max_steps": limit, **({"render": frames_from} if frames_from else {}),
                **({"first_episode": first_episode} if first_episode else {})},
                "rollouts": log,
                "build_seconds": round(time.perf_counter() - t0, 2)}

    return build_into(out, "libero", "LIBERO", MARKER, overwrite, record)
