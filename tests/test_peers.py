"""lerobot peers: ``scripts/train_peers.py`` trains tiny ACT and Diffusion Policy models for 2 steps
(lerobot's own training entry point) on a tiny real LeRobot dataset, and
:class:`wamkit.runtime.eval.peers.LeRobotPeerPolicy` drives them through the harness protocol."""

import importlib.util
import json
import threading
from pathlib import Path

import numpy as np
import pytest
import torch

from wamkit.runtime.eval.peers import LeRobotPeerPolicy, load_peer, resolve_pretrained_path
from wamkit.runtime.eval.protocol import Policy, PolicyError
from wamkit.testing.datasets import write_tiny_dataset

ROOT = Path(__file__).resolve().parents[1]
H = W = 64  # the demo dataset's geometry: cameras corner + gripper 64×64, state [4], action [4]
TINY = {
    "act": ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
            "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1"],
    "diffusion": ["--policy.down_dims=[16,32,64]", "--policy.diffusion_step_embed_dim=16",
                  "--policy.spatial_softmax_num_keypoints=8", "--policy.num_inference_steps=2"],
}


def _script():
    spec = importlib.util.spec_from_file_location("train_peers", ROOT / "scripts" / "train_peers.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def script():
    return _script()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("peers-data") / "tiny", episodes=2, frames=12, size=(H, W))


@pytest.fixture(scope="module")
def runs(script, dataset, tmp_path_factory):
    """Both tiny trainings, concurrently (each is mostly interpreter start-up)."""
    out = tmp_path_factory.mktemp("peers-runs")
    results, errors = {}, {}

    def run(policy):
        try:
            results[policy] = script.train(policy, out / policy, dataset, repo_id="test/tiny", steps=2,
                                           batch_size=2, num_workers=0, log_freq=1, save_freq=0, extra=TINY[policy],
                                           quiet=True, timeout=240, threads=1)
        except Exception as e:  # noqa: BLE001 - re-raised below
            errors[policy] = e

    threads = [threading.Thread(target=run, args=(p,)) for p in ("act", "diffusion")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise next(iter(errors.values()))
    return results


@pytest.fixture(scope="module")
def peers(runs):
    """One loaded peer per policy (loading imports lerobot's policy modules once); tests reset them.
    One torch thread: batch-1 inference is all small ops, which 2 threads on a shared 2-core machine
    slow down by 10-100x."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield {"act": load_peer(runs["act"]["output_dir"]),  # the run folder resolves to checkpoints/last
           "diffusion": LeRobotPeerPolicy(Path(runs["diffusion"]["pretrained_model"]))}
    torch.set_num_threads(threads)


def _obs(t, task="task 0"):
    obs = {}
    for i, cam in enumerate(("corner", "gripper")):
        img = np.zeros((H, W, 3), np.uint8)
        y = (t * 2 + i * 3) % (H - 6)
        img[y:y + 6, 4:10] = 255
        obs[f"observation.images.{cam}"] = img
    obs["observation.state"] = np.full(4, t, np.float32)
    obs["task"] = task
    return obs


def _stats(dataset):
    stats = json.loads((Path(dataset) / "meta" / "stats.json").read_text())["action"]
    return {k: np.asarray(v, np.float32) for k, v in stats.items()}


def test_training_outputs(runs):
    for policy, s in runs.items():
        assert s["steps"] == 2 and s["batch_size"] == 2
        assert s["learnable_params"] > 0 and np.isfinite(s["final_loss"])
        # the real lerobot-train entry point, run with the real accelerate (no stand-in module)
        assert s["command"][1:3] == ["-m", "lerobot.scripts.lerobot_train"], s["command"]
        assert [r["step"] for r in s["loss_curve"]] == [1, 2]
        model = Path(s["pretrained_model"])
        assert resolve_pretrained_path(s["output_dir"]) == model
        assert (model.parent.parent / "last").exists()
        assert json.loads((Path(s["output_dir"]) / "peer_summary.json").read_text())["policy"] == policy
        cfg = json.loads((model / "config.json").read_text())
        assert cfg["type"] == policy and cfg["push_to_hub"] is False and cfg["pretrained_backbone_weights"] is None
        train_cfg = json.loads((model / "train_config.json").read_text())
        assert train_cfg["wandb"]["enable"] is False and train_cfg["env"] is None
        assert train_cfg["env_eval_freq"] == 0


def test_flags(script, tmp_path):
    act = script.lerobot_train_flags("act", tmp_path, tmp_path / "out")
    dp = script.lerobot_train_flags("diffusion", tmp_path, tmp_path / "out", steps=400, extra=["--seed=3"])
    assert "--policy.chunk_size=16" in act and "--policy.n_action_steps=8" in act
    assert "--policy.horizon=16" in dp and "--policy.n_action_steps=8" in dp
    assert "--policy.scheduler_warmup_steps=20" in dp and dp[-1] == "--seed=3"
    for flags in (act, dp):
        for f in ("--wandb.enable=false", "--policy.push_to_hub=false", "--env_eval_freq=0", "--policy.device=cpu",
                  "--policy.pretrained_backbone_weights=null", "--batch_size=16"):
            assert f in flags
    with pytest.raises(ValueError):
        script.lerobot_train_flags("pi0", tmp_path, tmp_path / "out")


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_act_protocol(peers, policy):
    peer = peers[policy]
    assert isinstance(peer, Policy)
    assert peer.name == policy and peer.cameras == ["corner", "gripper"] and peer.image_size == (H, W)
    assert peer.n_action_steps == 8
    peer.reset()
    for t in range(10):  # crosses the replan after 8 steps
        a = peer.act(_obs(t))
        assert isinstance(a, np.ndarray) and a.dtype == np.float32 and a.shape == (4,)
        assert np.isfinite(a).all()


@pytest.mark.parametrize("policy", ["act", "diffusion"])
def test_reset_clears_the_queue(peers, policy):
    peer = peers[policy]
    seq = [_obs(t) for t in range(10)]
    peer.reset()
    first = np.stack([peer.act(o) for o in seq])
    queue = (lambda: peer.policy._action_queue) if policy == "act" else (lambda: peer.policy._queues["action"])
    assert len(queue()) == 6  # 8 - 2 actions left of the second chunk
    peer.reset()
    assert len(queue()) == 0
    again = np.stack([peer.act(o) for o in seq])
    np.testing.assert_array_equal(first, again)
    if policy == "act":  # deterministic: without a reset the queue carries on
        peer.reset()
        fresh = peer.act(seq[5])  # first action of a chunk planned on frame 5
        peer.reset()
        for o in seq[:5]:
            peer.act(o)
        assert not np.allclose(peer.act(seq[5]), fresh)  # 6th action of the chunk planned on frame 0


def test_act_actions_are_in_dataset_units(peers, dataset):
    """The adapter's action = the model's normalised output unnormalised with the dataset's
    action mean / std (ACT normalises actions by MEAN_STD), applied here by hand."""
    peer = peers["act"]
    st = _stats(dataset)
    obs = _obs(3)
    peer.reset()
    got = peer.act(obs)
    with torch.inference_mode():
        batch = peer.preprocessor(peer.to_batch(obs))
        chunk = peer.policy.predict_action_chunk(batch)[0].numpy()  # [16, 4] normalised
    assert chunk.shape == (16, 4)
    np.testing.assert_allclose(got, chunk[0] * st["std"] + st["mean"], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(peer.postprocessor(torch.from_numpy(chunk[:1])).numpy()[0], got, rtol=1e-4, atol=1e-3)
    # the tiny dataset's actions are episode·100 + frame: 0–11 and 100–111
    assert st["min"].min() == 0 and st["max"].max() == 111 and np.abs(got).max() > 5


def test_diffusion_actions_are_in_dataset_units(peers, dataset):
    """Diffusion Policy clips its normalised samples to [-1, 1] (MIN_MAX): unnormalised, every
    action lies in the dataset's [min, max] = [0, 111], far outside [-1, 1]."""
    peer = peers["diffusion"]
    st = _stats(dataset)
    peer.reset()
    acts = np.stack([peer.act(_obs(t)) for t in range(8)])
    assert (acts >= st["min"] - 1e-3).all() and (acts <= st["max"] + 1e-3).all()
    assert acts.max() > 5
    norm = (acts - st["min"]) / (st["max"] - st["min"]) * 2 - 1
    peer.reset()
    with torch.inference_mode():
        raw = peer.policy.select_action(peer.preprocessor(peer.to_batch(_obs(0))))
    assert raw.abs().max() <= 1 + 1e-5 and np.abs(norm).max() <= 1 + 1e-4


def test_bad_paths(tmp_path, runs):
    with pytest.raises(PolicyError, match="does not exist"):
        LeRobotPeerPolicy(tmp_path / "nope")
    with pytest.raises(PolicyError, match="not a lerobot pretrained_model folder"):
        load_peer(tmp_path)
    (tmp_path / "file").write_text("x")
    with pytest.raises(PolicyError, match="is not a folder"):
        load_peer(tmp_path / "file")
    half = tmp_path / "half"
    half.mkdir()
    (half / "config.json").write_text(
        (Path(runs["act"]["pretrained_model"]) / "config.json").read_text())
    with pytest.raises(PolicyError, match="model.safetensors"):
        load_peer(half)
    with pytest.raises(PolicyError, match="n_action_steps"):
        load_peer(runs["act"]["pretrained_model"], n_action_steps=17)


def test_bad_observation(peers):
    peer = peers["act"]
    obs = _obs(0)
    del obs["observation.images.gripper"]
    with pytest.raises(PolicyError, match="gripper"):
        peer.act(obs)
    obs = _obs(0)
    obs["observation.images.corner"] = np.zeros((32, 32, 3), np.uint8)
    with pytest.raises(PolicyError, match="64, 64, 3"):
        peer.act(obs)


def test_wamkit_eval_runs_a_peer_with_replan(runs, tmp_path, capsys):
    """`wamkit eval --checkpoint <lerobot-train output> --replan K`: the peer executes K actions per chunk."""
    from wamkit.cli import main

    out = tmp_path / "eval"
    assert main(["eval", "--checkpoint", str(runs["act"]["output_dir"]), "--replan", "2", "--tasks", "reach-v3",
                 "--episodes", "1", "--max-steps", "3", "--workers", "0", "--videos", "0", "--out", str(out)]) == 0
    assert json.loads((out / "eval.json").read_text())["policy"]["options"]["n_action_steps"] == 2
