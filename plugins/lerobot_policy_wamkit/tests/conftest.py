"""Shared fixtures: one tiny trained wamkit run (fast-wam, 2 steps, on a 2-episode demo dataset
recorded in the real simulator) and its ``wamkit export`` folder."""

import os

import pytest
import yaml

from wamkit.runtime.data import demo

SIZE = (32, 32)


@pytest.fixture(scope="session")
def run(tmp_path_factory):
    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.trainer import Trainer

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    tmp = tmp_path_factory.mktemp("lerobot-policy")
    data = demo.build_demo_dataset(tmp / "push", tasks=("push-v3",), episodes=2, seed=0, image_size=SIZE,
                                   progress=False)
    overlay = {"model": {"size": "tiny", "dims": {"text_dim": 384}},
               "data": {"datasets": [{"root": str(data), "repo_id": demo.REPO_ID}], "image_size": list(SIZE),
                        "num_frames": 9, "video_stride": 2},
               "train": {"steps": 2, "batch_size": 2, "save_every": 2, "log_every": 1, "num_workers": 0,
                         "run_dir": str(tmp)}}
    (tmp / "overlay.yaml").write_text(yaml.safe_dump(overlay))
    Trainer(resolve("fast-wam", [tmp / "overlay.yaml"]), tmp / "tiny", log=lambda m: None).train()
    return tmp / "tiny"


@pytest.fixture(scope="session")
def folder(run, tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "fast-wam-lerobot"
    from wamkit.cli import main

    assert main(["export", "--checkpoint", str(run), "--out", str(out), "--n-action-steps", "4"]) == 0
    return out
