"""The Meta-World demo dataset, built for real at 32×32 (a few seconds per build)."""

import importlib.util
import json

import numpy as np
import pytest

from wamkit.cli import main
from wamkit.runtime.data import demo  # sets MUJOCO_GL=egl before anything imports mujoco

if importlib.util.find_spec("metaworld") is None or importlib.util.find_spec("mujoco") is None:
    pytest.skip("needs the sim extra (metaworld, mujoco)", allow_module_level=True)

pytestmark = pytest.mark.sim

SMALL = dict(tasks=("push-v3",), episodes=2, seed=0, image_size=(32, 32))


@pytest.fixture(autouse=True)
def _offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")


def _open(root, **kw):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(demo.REPO_ID, root=root, **kw)


def _column(root, key):
    return np.stack([np.asarray(v) for v in _open(root).hf_dataset[key]])


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "push"
    return demo.build_demo_dataset(out, progress=False, **SMALL)


def test_reopens_with_expected_schema(built):
    ds = _open(built)
    assert ds.fps == demo.FPS == 20 and ds.meta.total_episodes == 2
    feats = ds.meta.features
    assert feats["observation.images.corner"]["dtype"] == "video"
    assert tuple(feats["observation.images.corner"]["shape"]) == (32, 32, 3)
    assert tuple(feats["observation.images.gripper"]["shape"]) == (32, 32, 3)
    assert feats["observation.state"]["dtype"] == feats["action"]["dtype"] == "float32"
    assert not [k for k in feats if k.startswith("observation.depth.")]
    assert list(ds.meta.tasks.index) == ["push the puck to the goal"]
    x = ds[0]
    assert x["observation.images.corner"].shape == (3, 32, 32) and x["observation.state"].shape == (4,)
    assert x["action"].shape == (4,) and x["task"] == "push the puck to the goal"
    assert float(x["action"].abs().max()) <= 1.0
    rec = demo.read_marker(built)
    assert rec["params"] == demo.demo_params(**SMALL) and rec["frames"] == len(ds)


def test_delta_timestamps_give_chunks_and_pad_flags(built):
    ds = _open(built, delta_timestamps={"action": [i / 20 for i in range(16)],
                                        "observation.images.corner": [0, 4 / 20, 8 / 20]})
    ep = ds.meta.episodes[0]
    last = ep["dataset_to_index"] - 1
    x = ds[last - 2]  # 3 frames from the end of episode 0
    assert x["action"].shape == (16, 4) and x["observation.images.corner"].shape == (3, 3, 32, 32)
    assert x["action_is_pad"].tolist() == [False] * 3 + [True] * 13
    assert x["observation.images.corner_is_pad"].tolist() == [False, True, True]
    assert not ds[0]["action_is_pad"].any()


def test_episodes_are_successful_and_replay(built):
    """Each episode ends with POST_SUCCESS_STEPS+1 success frames, and replaying its actions
    from its recorded seed reproduces its states exactly and solves the task."""
    ds = _open(built)
    success = _column(built, "next.success").reshape(-1)
    states, actions = _column(built, "observation.state"), _column(built, "action")
    rec = demo.read_marker(built)
    for ep, log in zip(ds.meta.episodes, rec["episode_seeds"], strict=True):
        lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
        s = success[lo:hi]
        first = int(np.argmax(s))
        assert s[first] and first == (hi - lo) - 1 - demo.POST_SUCCESS_STEPS and s[first:].all()
        sim = demo.TaskSim(log["task"], SMALL["seed"], (8, 8), ("corner",), depth=False)
        try:
            obs = sim.reset(log["seed"])
            for t in range(hi - lo):
                np.testing.assert_array_equal(obs[:4].astype(np.float32), states[lo + t])
                obs, _, _, _, info = sim.env.step(actions[lo + t])
            assert info["success"]
        finally:
            sim.close()


def test_deterministic_under_seed_and_cli_verb(built, tmp_path, capsys):
    same = tmp_path / "same"
    argv = ["data", "demo", "--tasks", "push-v3", "--episodes", "2", "--seed", "0",
            "--image-size", "32", "32", "--out", str(same), "--no-progress"]
    assert main(argv) == 0
    out = capsys.readouterr()
    assert out.out.splitlines()[0] == str(same) and "2 episodes" in out.out
    assert "wrote" in out.err
    np.testing.assert_array_equal(_column(built, "action"), _column(same, "action"))
    np.testing.assert_array_equal(_column(built, "observation.state"), _column(same, "observation.state"))
    assert main(argv) == 0  # second time: reused, not rebuilt
    assert "reusing" in capsys.readouterr().err

    other = demo.build_demo_dataset(tmp_path / "other", progress=False, **{**SMALL, "episodes": 1, "seed": 1})
    a, b = _column(built, "action"), _column(other, "action")
    n = min(len(a), len(b))
    assert len(a) != len(b) or not np.array_equal(a[:n], b[:n])


def test_depth_features(tmp_path):
    out = demo.build_demo_dataset(tmp_path / "d", tasks=("reach-v3",), episodes=1, image_size=(32, 32),
                                  depth=True, progress=False)
    ds = _open(out)
    assert sorted(ds.meta.depth_keys) == ["observation.depth.corner", "observation.depth.gripper"]
    info = json.loads((out / "meta" / "info.json").read_text())["features"]["observation.depth.corner"]
    assert info["dtype"] == "video" and info["shape"] == [32, 32, 1] and info["info"]["is_depth_map"]
    x = ds[0]
    d = x["observation.depth.corner"]  # float32 millimetres
    assert d.shape == (1, 32, 32) and d.dtype.is_floating_point
    assert 300 < float(d.min()) and float(d.max()) <= demo.DEPTH_MAX_M * 1000 + 1
    g = x["observation.depth.gripper"]
    assert float(g.min()) < float(d.min())  # the wrist camera is close to the table
    assert x["observation.images.corner"].shape == (3, 32, 32)
    # round trip: re-render the first frame from the recorded seed; 12-bit log codes lose < 1 mm
    sim = demo.TaskSim("reach-v3", 0, (32, 32), demo.DEFAULT_CAMERAS, depth=True)
    try:
        sim.reset(demo.read_marker(out)["episode_seeds"][0]["seed"])
        ref = sim.render()
    finally:
        sim.close()
    for key in ("observation.depth.corner", "observation.depth.gripper"):
        np.testing.assert_allclose(x[key][0].numpy(), ref[key][..., 0] * 1000, atol=1.5)


def test_interrupted_build_leaves_nothing(tmp_path):
    out = tmp_path / "broken"

    def boom(task, index, frames):
        raise KeyboardInterrupt("simulated interrupt")

    with pytest.raises(KeyboardInterrupt):
        demo.build_demo_dataset(out, tasks=("reach-v3",), episodes=2, image_size=(32, 32),
                                progress=False, on_episode=boom)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_a_build_whose_experts_never_succeed_is_one_line_and_leaves_nothing(tmp_path, capsys):
    out = tmp_path / "never"
    assert main(["data", "demo", "--out", str(out), "--tasks", "reach-v3", "--episodes", "1", "--max-steps", "3",
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("wamkit data: demo dataset: no scripted episode of reach-v3 succeeded within max_steps=3 (")
    assert err.endswith("raise --max-steps") and not out.exists()


def test_existing_out_and_ensure(built, tmp_path, monkeypatch, capsys):
    with pytest.raises(FileExistsError):
        demo.build_demo_dataset(built, progress=False, **SMALL)
    assert demo.ensure_demo_dataset(root=built, **SMALL) == built
    assert "reusing" in capsys.readouterr().err
    with pytest.raises(ValueError, match="other parameters"):
        demo.ensure_demo_dataset(root=built, **{**SMALL, "episodes": 3})
    with pytest.raises(ValueError, match="at least 32"):
        demo.demo_params(image_size=(16, 16))
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    assert main(["data", "demo", "--tasks", "push-v3", "--out", str(foreign), "--no-progress"]) == 2
    assert "not a demo dataset" in capsys.readouterr().err and (foreign / "notes.txt").exists()
    monkeypatch.setenv("WAMKIT_DATA", str(tmp_path))
    root = demo.default_demo_root(**SMALL)
    assert root.parent == tmp_path and root.name.startswith("metaworld-demo-")
    assert root == demo.default_demo_root(**{**SMALL, "tasks": ["push-v3"], "image_size": [32, 32]})
    assert root != demo.default_demo_root(**{**SMALL, "seed": 1})
    assert demo.default_demo_root() != root


def test_a_parallel_build_writes_the_serial_builds_episodes(tmp_path):
    """Rollouts run ahead in two worker processes (attempts in any order, the next task's started
    while this one's last run):
    the same tables, frames and build record as the serial build — here with failed attempts, a task
    that runs out of attempts (push at 60 steps) and a task switch while attempts are in flight."""
    import torch

    params = dict(tasks=("push-v3", "reach-v3"), episodes=2, seed=0, image_size=(32, 32), max_steps=60)
    ser = demo.build_demo_dataset(tmp_path / "ser", progress=False, workers=0, **params)
    par = demo.build_demo_dataset(tmp_path / "par", progress=False, workers=2, **params)
    ms, mp = demo.read_marker(ser), demo.read_marker(par)
    assert ms["per_task"] == mp["per_task"] and ms["episode_seeds"] == mp["episode_seeds"]
    assert ms["per_task"]["push-v3"]["attempts"] > ms["per_task"]["push-v3"]["episodes"]  # failures happened
    for ti, task in enumerate(params["tasks"]):  # each task's episodes come from its own attempt seeds, in order
        tried = [demo.episode_seed(0, ti, a) for a in range(ms["per_task"][task]["attempts"])]
        kept = [e["seed"] for e in ms["episode_seeds"] if e["task"] == task]
        assert kept == [s for s in tried if s in kept] and len(kept) == ms["per_task"][task]["episodes"]
    for key in ("action", "observation.state", "episode_index", "frame_index"):
        np.testing.assert_array_equal(_column(ser, key), _column(par, key))
    a, b = _open(ser), _open(par)
    for i in range(len(a)):
        for cam in ("corner", "gripper"):
            assert torch.equal(a[i][f"observation.images.{cam}"], b[i][f"observation.images.{cam}"]), (i, cam)
