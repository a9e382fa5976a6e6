"""A Push-T dataset recorded through lerobot's own API (``LeRobotDataset.create`` / ``add_frame`` /
``save_episode``): :class:`~wamkit.runtime.sim.pusht.ScriptedPusher` rollouts in gym-pusht, one
top-down camera ``observation.images.top`` (96 × 96 by default), 2-d ``observation.state`` (the
agent's position) and 2-d ``action`` (its target position), 10 fps, plus
``observation.environment_state`` (agent, block pose) and ``next.reward`` / ``next.success``.

Another shape than the Meta-World demo (one square camera, 2-d state and action, half the fps),
for training and evaluating wamkit on a dataset it was not built around. Only successful
rollouts are kept (the pusher succeeds in 40 % of them on seeds 0-19); each episode ends at its success.
Written to a temp folder and renamed at the end, with ``wamkit_pusht.json`` (the parameters
and per-episode seeds) written last.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from wamkit.runtime.data.recorded import build_into, lerobot_writer
from wamkit.runtime.data.recorded import read_marker as _read_marker
from wamkit.runtime.sim.pusht import CAMERA, FPS, IMAGE_SIZE, MAX_STEPS, PushTSim, ScriptedPusher

REPO_ID = "wamkit/pusht-scripted"
MARKER = "wamkit_pusht.json"


def features(image_size: Sequence[int]) -> dict[str, dict]:
    """The LeRobot feature spec of the Push-T dataset."""
    h, w = (int(x) for x in image_size)
    return {
        f"observation.images.{CAMERA}": {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (2,), "names": ["agent_x", "agent_y"]},
        "observation.environment_state": {"dtype": "float32", "shape": (5,),
                                          "names": ["agent_x", "agent_y", "block_x", "block_y", "block_angle"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["target_x", "target_y"]},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }


def rollout(sim: PushTSim, seed: int, max_steps: int = MAX_STEPS) -> tuple[list[dict[str, Any]], bool]:
    """One scripted episode from ``seed``: its frames (observation before each action) and success."""
    pusher = ScriptedPusher(seed=seed)
    obs = sim.reset(seed)
    frames: list[dict[str, Any]] = []
    ok = False
    for _ in range(max_steps):
        action = pusher.act(obs)
        nxt, ok, done, info = sim.step(action)
        frame = {k: v for k, v in obs.items() if k != "task"}
        frame.update({"action": action.astype(np.float32), "task": obs["task"],
                      "next.reward": np.array([info["reward"]], dtype=np.float32),
                      "next.success": np.array([ok])})
        frames.append(frame)
        obs = nxt
        if ok or done:
            break
    return frames, ok


def read_marker(root: Path) -> dict[str, Any] | None:
    return _read_marker(root, MARKER)


def build_pusht_dataset(out: Path, episodes: int = 20, seed: int = 0, image_size: Sequence[int] = IMAGE_SIZE,
                        max_steps: int = MAX_STEPS, max_attempts: int | None = None, *, overwrite: bool = False,
                        on_episode: Callable[[int, int, int], None] | None = None) -> Path:
    """Record ``episodes`` successful scripted Push-T episodes at ``out``; returns ``out``.

    Rollout ``i`` starts from seed ``seed + i``; at most ``max_attempts`` (default 5 × episodes
    + 5) are tried and a shortfall is recorded in the marker. ``on_episode(index, attempts,
    frames)`` after each saved episode. An existing ``out`` is refused unless ``overwrite`` and it
    is an earlier Push-T build (its marker) or empty."""
    max_attempts = max_attempts or 5 * episodes + 5
    t0 = time.perf_counter()

    def record(tmp: Path) -> dict[str, Any]:
        sim = PushTSim(image_size, max_steps)
        kept, attempts, log = 0, 0, []
        try:
            with lerobot_writer(tmp, REPO_ID, FPS, features(image_size), "pusher") as ds:
                while kept < episodes and attempts < max_attempts:
                    frames, ok = rollout(sim, seed + attempts, max_steps)
                    attempts += 1
                    if not ok:
                        continue
                    for f in frames:
                        ds.add_frame(f)
                    ds.save_episode(parallel_encoding=False)
                    log.append({"seed": seed + attempts - 1, "frames": len(frames)})
                    if on_episode is not None:
                        on_episode(kept, attempts, len(frames))
                    kept += 1
                if kept == 0:
                    raise RuntimeError(f"pusht dataset: no successful episode in {attempts} rollouts")
        finally:
            sim.close()
        return {"repo_id": REPO_ID, "fps": FPS, "episodes": kept, "attempts": attempts,
                "frames": sum(e["frames"] for e in log), "params": {"episodes": episodes, "seed": seed,
                "image_size": list(image_size), "max_steps": max_steps}, "episode_seeds": log,
                "build_seconds": round(time.perf_counter() - t0, 2)}

    return build_into(out, "pusht", "Push-T", MARKER, overwrite, record)
