"""``lerobot_policy_wamkit``: a real (tiny) trained wamkit run, exported with ``wamkit export``,
loads back through lerobot's own plugin discovery, config parser, policy factory and processor
pipelines, and acts exactly (bit for bit) as ``wamkit.load_policy`` — stepwise, in lerobot's
rollout loop on the real simulator, and through the ``lerobot-eval`` CLI."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim

SIZE = (32, 32)  # the conftest run's image size


def _lerobot_load(folder: Path, **config_overrides):
    """The policy and processors as lerobot's tools get them (plugin discovery, factory)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    cfg = PreTrainedConfig.from_pretrained(folder)
    for k, v in config_overrides.items():
        setattr(cfg, k, v)
    cfg.pretrained_path = folder
    policy = get_policy_class(cfg.type).from_pretrained(folder, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(folder), preprocessor_overrides={
        "device_processor": {"device": "cpu"}, "rename_observations_processor": {"rename_map": {}}})
    return policy, pre, post


def _obs(rng):
    return {"observation.images.corner": rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8),
            "observation.images.gripper": rng.integers(0, 256, (*SIZE, 3), dtype=np.uint8),
            "observation.state": rng.normal(size=4).astype(np.float32), "task": "push the puck to the goal"}


def _batch(obs):
    """What lerobot's ``preprocess_observation`` + ``add_envs_task`` make of one env observation."""
    b = {k: torch.from_numpy(v).permute(2, 0, 1)[None].float() / 255 for k, v in obs.items() if "images" in k}
    b["observation.state"] = torch.from_numpy(obs["observation.state"])[None]
    b["task"] = [obs["task"]]
    return b


def test_export_folder_layout(folder, run):
    import wamkit

    cfg = json.loads((folder / "config.json").read_text())
    assert cfg["type"] == "wamkit" and cfg["n_action_steps"] == 4
    assert cfg["chunk_size"] == wamkit.load_policy(run).horizon == 8  # the tiny profile's action horizon
    assert cfg["input_features"]["observation.images.corner"]["shape"] == [3, *SIZE]
    assert cfg["output_features"]["action"] == {"type": "ACTION", "shape": [4]}
    pre = json.loads((folder / "policy_preprocessor.json").read_text())
    assert [s["registry_name"] for s in pre["steps"]][-1] == "wamkit_normalize_state"
    assert (folder / pre["steps"][-1]["state_file"]).is_file()
    assert not (folder / "optimizer.safetensors").exists()  # inference only
    from wamkit.runtime.train.checkpoint import resolve

    ckpt = resolve(run)[1]
    assert (folder / "model.safetensors").read_bytes() == (ckpt / "model.safetensors").read_bytes()


def test_lerobot_factory_gives_bit_identical_actions(folder, run):
    """select_action through lerobot's processors equals load_policy(run).act, every step; the
    queue empties on reset; predict_action_chunk is the chunk of the run's horizon."""
    import wamkit
    from lerobot_policy_wamkit.modeling_wamkit import WamkitPolicy

    policy, pre, post = _lerobot_load(folder)
    assert isinstance(policy, WamkitPolicy) and not policy.training
    assert sum(p.numel() for p in policy.parameters()) == sum(p.numel() for p in policy.wam.model.parameters()) > 0
    plain = wamkit.load_policy(run, replan=4)
    rng = np.random.default_rng(0)
    observations = [_obs(rng) for _ in range(9)]
    torch.manual_seed(11)
    mine = [plain.act(o) for o in observations]
    torch.manual_seed(11)
    theirs = [post(policy.select_action(pre(_batch(o))))[0].numpy() for o in observations]
    assert np.array_equal(np.stack(mine), np.stack(theirs))
    assert len(plain.replan_ms) == 3  # 9 steps at 4 per chunk

    policy.reset()
    assert not policy._queue
    policy.to("cpu")  # a move to the device it is on changes nothing
    chunk = policy.predict_action_chunk(pre(_batch(observations[0])))
    assert chunk.shape == (1, plain.horizon, 4)
    # a different seed gives different actions: the equality above is not a constant policy
    torch.manual_seed(12)
    other = post(policy.select_action(pre(_batch(observations[0]))))[0].numpy()
    assert not np.array_equal(other, theirs[0])


def test_an_export_on_the_hub_loads_by_repo_id(folder, run, tmp_path, monkeypatch):
    """``--policy.path=owner/name``: lerobot's factory (config, weights, processors) and the policy
    resolve the export through huggingface_hub's real cache (``models--owner--name/refs/main`` ->
    ``snapshots/<commit>``, offline). The cache starts with what lerobot's own loader fetches
    file by file (config, weights, processors); the rest of the folder (``config.yaml``,
    ``trainer.json``, the statistics) only arrives through the ``snapshot_download`` that
    ``WamkitPolicy.from_pretrained`` makes — played here by copying the export into the snapshot,
    as the download would (there is no network). The policy then acts as the local folder does."""
    import shutil

    import huggingface_hub
    import huggingface_hub.constants as hub

    import wamkit

    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "hub" / "models--someone--wamkit-tiny"
    snap = repo / "snapshots" / commit
    snap.mkdir(parents=True)
    for f in folder.iterdir():  # what hf_hub_download would have fetched for lerobot's loaders
        if f.name in ("config.json", "model.safetensors") or f.name.startswith("policy_"):
            shutil.copy(f, snap / f.name)
    (repo / "refs").mkdir()
    (repo / "refs" / "main").write_text(commit)
    monkeypatch.setattr(hub, "HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setattr(hub, "HF_HUB_OFFLINE", True)
    monkeypatch.chdir(tmp_path)  # no local folder of that name
    real, calls = huggingface_hub.snapshot_download, []

    def download(repo_id, **kwargs):  # the network's part: the whole repo lands in the snapshot
        calls.append(repo_id)
        shutil.copytree(folder, snap, dirs_exist_ok=True)
        return real(repo_id, **kwargs)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", download)
    policy, pre, post = _lerobot_load("someone/wamkit-tiny")
    assert calls == ["someone/wamkit-tiny"]
    obs, plain = _obs(np.random.default_rng(5)), wamkit.load_policy(run, replan=4)
    torch.manual_seed(2)
    theirs = post(policy.select_action(pre(_batch(obs))))[0].numpy()
    torch.manual_seed(2)
    assert np.array_equal(plain.act(obs), theirs)
    with pytest.raises(Exception, match="someone/missing|offline|cache"):
        _lerobot_load("someone/missing")


def test_lerobot_rollout_executes_what_the_harness_executes(folder, run):
    """lerobot's own rollout loop on the simulator (MetaWorldGymEnv) executes the actions
    WamPolicy gives on wamkit's MetaWorldEnv for the same seeds."""
    import gymnasium as gym
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import rollout

    from wamkit.runtime.eval.envs import MetaWorldEnv
    from wamkit.runtime.eval.lerobot_policy import MetaWorldGymEnv
    from wamkit.runtime.eval.policy import WamPolicy

    policy, pre, post = _lerobot_load(folder)
    venv = gym.vector.SyncVectorEnv([lambda: MetaWorldGymEnv("push-v3", image_size=SIZE, max_steps=10)])
    torch.manual_seed(3)
    try:
        out = rollout(venv, policy, PolicyProcessorPipeline(steps=[]), PolicyProcessorPipeline(steps=[]), pre, post,
                      seeds=[21])
    finally:
        venv.close()
    plain = WamPolicy(run, replan=4)
    env = MetaWorldEnv("push-v3", image_size=SIZE, max_steps=10)
    try:
        torch.manual_seed(3)
        obs = env.reset(21)
        mine = []
        for _ in range(10):
            mine.append(plain.act(obs))
            obs, _, _ = env.step(mine[-1])
    finally:
        env.close()
    assert out["action"].shape == (1, 10, 4)
    assert np.array_equal(out["action"][0].numpy(), np.stack(mine))


def test_refusals_name_the_problem(folder, run, tmp_path, capsys):
    from lerobot_policy_wamkit.configuration_wamkit import WamkitConfig
    from lerobot_policy_wamkit.modeling_wamkit import WamkitPolicy
    from wamkit.cli import main

    assert main(["export", "--checkpoint", str(tmp_path / "missing"), "--out", str(tmp_path / "x")]) == 2
    assert "not a wamkit run directory" in capsys.readouterr().err and not (tmp_path / "x").exists()
    assert main(["export", "--checkpoint", str(run), "--out", str(folder)]) == 2
    assert "--overwrite" in capsys.readouterr().err

    from lerobot_policy_wamkit.export import export

    with pytest.raises(FileExistsError, match="is not a wamkit export"):
        export(run, run.parent, overwrite=True)  # --out above the run would delete it
    with pytest.raises(FileExistsError, match="is not a wamkit export"):
        export(run, run / "checkpoints", overwrite=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="is not a folder"):
        export(run, tmp_path / "file")
    redo = export(run, tmp_path / "redo")
    (redo / "stale.txt").write_text("from the previous export")
    assert export(run, redo, overwrite=True) == redo and not (redo / "stale.txt").exists()
    assert (run / "config.yaml").is_file() and sorted(p.name for p in tmp_path.iterdir()) == ["file", "redo"]

    with pytest.raises(ValueError, match="policy.n_action_steps=17"):
        WamkitConfig(chunk_size=16, n_action_steps=17, device="cpu")
    with pytest.raises(ValueError, match="policy.chunk_size=16, but the wamkit run predicts 8"):
        _lerobot_load(folder, chunk_size=16, n_action_steps=4)
    import shutil

    other = shutil.copytree(folder, tmp_path / "renamed")
    cfg = json.loads((other / "config.json").read_text())
    cfg["input_features"]["observation.images.top"] = cfg["input_features"].pop("observation.images.corner")
    (other / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="lists cameras"):
        _lerobot_load(other)
    from lerobot.configs.policies import PreTrainedConfig

    loaded = PreTrainedConfig.from_pretrained(folder)
    fresh = WamkitPolicy(loaded)  # lerobot's "fresh policy" path: no weights to serve
    with pytest.raises(RuntimeError, match="no weights"):
        fresh.select_action({})
    from lerobot_policy_wamkit.modeling_wamkit import TrainingRefused

    with pytest.raises(TrainingRefused, match="wamkit train"):
        fresh.forward({})
    with pytest.raises(TrainingRefused, match="wamkit train"):
        fresh.get_optim_params()


def test_lerobot_train_is_refused_in_one_line(tmp_path):
    """docs/lerobot.md's ``lerobot-train --policy.type=wamkit`` command, the real CLI, on a tiny
    LeRobot dataset (shortened): exit 1 with the reason and the wamkit command as its last line, no
    traceback, nothing about an empty parameter list."""
    import os
    import re
    import shlex
    import subprocess
    import sys

    from wamkit.testing.datasets import write_tiny_dataset

    doc = (Path(__file__).resolve().parents[3] / "docs" / "lerobot.md").read_text()
    (cmd,) = re.findall(r"<!-- worked example: run by plugins/lerobot_policy_wamkit/tests/test_lerobot_policy.py[^\n]*\n"
                        r"```bash\n(.*?)\n```", doc, re.S)
    data = write_tiny_dataset(tmp_path / "tiny", episodes=1, frames=20, size=(32, 32))
    argv = shlex.split(cmd.replace("path/to/dataset", str(data)).replace("path/to/", f"{tmp_path}/"))
    assert argv[:3] == [".venv/bin/python", "-m", "lerobot.scripts.lerobot_train"]
    flags = dict(a.split("=", 1) for a in argv[3:])
    assert flags["--policy.type"] == "wamkit"
    flags.update({"--dataset.repo_id": "test/tiny", "--steps": "2", "--batch_size": "2", "--num_workers": "0",
                  "--wandb.enable": "false", "--save_checkpoint": "false"})
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, *argv[1:3], *(f"{k}={v}" for k, v in flags.items())], capture_output=True,
                          text=True, env=env, cwd=tmp_path, timeout=300)
    assert proc.returncode == 1, (proc.stdout + proc.stderr)[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("lerobot-train cannot train a wamkit policy") and "wamkit train --preset" in last, last
    assert "Traceback" not in proc.stderr and "empty parameter list" not in proc.stderr


def test_moving_the_policy_moves_its_encoders(folder):
    """lerobot's policy server moves a loaded policy to the client's device: the codec, the text
    encoder and where inputs go follow the transformer (the meta device stands in for a GPU)."""
    policy, _, _ = _lerobot_load(folder)
    policy.to("meta")
    wam = policy.wam
    assert wam.device.type == "meta" and wam.encoders.device.type == "meta"
    for module in (wam.model, wam.codec, wam.encoders.text):
        assert {p.device.type for p in module.parameters()} <= {"meta"}


def test_what_a_killed_export_left_is_cleaned_or_put_back(folder, run, tmp_path):
    import shutil
    import subprocess

    from lerobot_policy_wamkit.export import export

    dead = subprocess.Popen(["true"])
    dead.wait()  # a process id that no longer runs
    (tmp_path / f".pol.export-{dead.pid}").mkdir()  # the half-written folder of an export killed mid-copy
    shutil.copytree(folder, tmp_path / f".pol.replaced-{dead.pid}")  # the previous export it had stepped aside
    from lerobot_policy_wamkit.export import _clean_stale

    _clean_stale(tmp_path / "pol")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pol"]  # temp removed, the previous export back
    assert (tmp_path / "pol" / "model.safetensors").read_bytes() == (folder / "model.safetensors").read_bytes()
    (tmp_path / f".pol.export-{dead.pid}").mkdir()
    assert export(run, tmp_path / "pol", overwrite=True) == tmp_path / "pol"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pol"]


def test_export_rename_declares_a_camera_under_the_envs_key(folder, run, tmp_path):
    """``--rename corner=observation.image``: config.json declares that key, lerobot's factory loads
    it, and a batch carrying the camera there gives the unrenamed export's actions bit for bit;
    bad renames are refused by name (CLI: exit 2)."""
    from lerobot_policy_wamkit.export import export

    from wamkit.cli import main
    from wamkit.interop import PolicyError

    out = export(run, tmp_path / "renamed", n_action_steps=4, rename={"corner": "observation.image"})
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["camera_keys"] == {"corner": "observation.image"}
    assert sorted(k for k, f in cfg["input_features"].items() if f["type"] == "VISUAL") == [
        "observation.image", "observation.images.gripper"]
    renamed, pre_r, _ = _lerobot_load(out)
    plain, pre_p, _ = _lerobot_load(folder)
    batch = _batch(_obs(np.random.default_rng(3)))
    moved = {("observation.image" if k == "observation.images.corner" else k): v for k, v in batch.items()}
    torch.manual_seed(5)
    want = plain.predict_action_chunk(pre_p(batch))
    torch.manual_seed(5)
    np.testing.assert_array_equal(renamed.predict_action_chunk(pre_r(moved)).numpy(), want.numpy())
    with pytest.raises(KeyError, match="observation.image"):
        renamed.predict_action_chunk(pre_r(batch))  # the old key no longer carries the camera

    for bad, match in [({"top": "observation.image"}, "has no camera 'top'"),
                       ({"corner": "observation.state"}, "not a lerobot image key"),
                       ({"gripper": "observation.images.corner"}, "would carry cameras corner, gripper")]:
        with pytest.raises(PolicyError, match=match):
            export(run, tmp_path / "bad", rename=bad)
    assert not (tmp_path / "bad").exists()
    for argv in (["--rename", "corner"], ["--rename", "corner=observation.image", "--rename", "corner=observation.images.x"]):
        assert main(["export", "--checkpoint", str(run), "--out", str(tmp_path / "cli"), *argv]) == 2


def test_live_images_of_another_size_warn_once_per_camera(folder, run):
    """The run was trained on 32x32 frames: 48x64 images are fitted all the same, with one
    ImageSizeWarning per camera; an export declared for 48x64 cameras expects them (no warning)."""
    import warnings

    import wamkit
    from wamkit.runtime.eval.policy import ImageSizeWarning

    policy = wamkit.load_policy(run)
    assert policy.image_sizes == {"corner": SIZE, "gripper": SIZE} and policy.image_size == SIZE
    state, tasks = torch.zeros(1, 4), ["push the puck to the goal"]
    wide = {c: torch.rand(1, 3, 48, 64) for c in ("corner", "gripper")}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        policy.predict_chunk({c: torch.rand(1, 3, *SIZE) for c in ("corner", "gripper")}, state, tasks)
        assert not [w for w in caught if issubclass(w.category, ImageSizeWarning)]
        policy.predict_chunk(wide, state, tasks)
        policy.predict_chunk(wide, state, tasks)
    got = [str(w.message) for w in caught if issubclass(w.category, ImageSizeWarning)]
    assert len(got) == 2 and "camera 'corner' delivers 48x64 images" in got[0] and "expects 32x32" in got[0]

    from lerobot_policy_wamkit.export import export

    declared, _, _ = _lerobot_load(export(run, Path(folder).parent / "wide48", cameras=(48, 64)))
    assert declared.wam.image_sizes == {"corner": (48, 64), "gripper": (48, 64)}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        declared.predict_action_chunk({**{f"observation.images.{c}": v for c, v in wide.items()},
                                       "observation.state": state, "task": tasks})
    assert not [w for w in caught if issubclass(w.category, ImageSizeWarning)]
