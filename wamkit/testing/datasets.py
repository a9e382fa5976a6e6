"""Tiny real LeRobot datasets for tests: a bright square moving across each camera, an
action equal to ``episode·100 + frame`` in every dimension, state ``= frame``."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def write_tiny_dataset(root: str | os.PathLike, episodes: int = 2, frames: int = 12, cameras=("corner", "gripper"),
                       size=(32, 32), fps: int = 20, action_dim: int = 4, state_dim: int = 4,
                       repo_id: str = "test/tiny", tasks=None, extra: dict[str, int] | None = None,
                       extra_dtype: str = "float32") -> Path:
    """``extra``: more columns by name and width (of ``extra_dtype``), each ``= 10 · frame`` in every
    dimension."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    h, w = size
    feats = {f"observation.images.{c}": {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
             for c in cameras}
    feats["observation.state"] = {"dtype": "float32", "shape": (state_dim,), "names": None}
    feats["action"] = {"dtype": "float32", "shape": (action_dim,), "names": None}
    for key, dim in (extra or {}).items():
        feats[key] = {"dtype": extra_dtype, "shape": (dim,), "names": None}
    ds = LeRobotDataset.create(repo_id, fps=fps, features=feats, root=Path(root), use_videos=True)
    for ep in range(episodes):
        for t in range(frames):
            frame = {}
            for i, c in enumerate(cameras):
                img = np.zeros((h, w, 3), np.uint8)
                y = (t * 2 + i * 3) % (h - 6)
                img[y:y + 6, 4 + ep:10 + ep] = 255
                frame[f"observation.images.{c}"] = img
            frame["observation.state"] = np.full(state_dim, t, np.float32)
            frame["action"] = np.full(action_dim, ep * 100 + t, np.float32)
            for key, dim in (extra or {}).items():
                frame[key] = np.full(dim, 10 * t, extra_dtype)
            frame["task"] = (tasks or [f"task {k}" for k in range(episodes)])[ep]
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return Path(root)
