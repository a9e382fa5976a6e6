"""lerobot_env_wamkit: discovery by lerobot, the config's fields and errors, the seed rule, and the
same episodes through ``lerobot-eval`` (the real CLI, a subprocess) and wamkit's harness.

The policy is a tiny ACT trained for 2 steps with lerobot's own ``lerobot-train``
(``scripts/train_peers.py``, as ``tests/test_peers.py`` does) on a tiny LeRobot dataset in the demo
geometry (cameras corner + gripper 64×64, state [4], action [4]). It succeeds 0 % of the time, so
the episodes are compared on what could differ: the scene seed, the first observation each policy
saw (SHA-1 of its images and state), the instruction, the step count and the SHA-1 of every
executed action."""

import hashlib
import importlib.metadata
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.sim

ROOT = Path(__file__).resolve().parents[3]
TASK, AXIS, LEVEL, CELL = "push-v3", "lighting", 2, "lighting-2"
STEPS = 12  # episode length: 12 steps cross ACT's re-plan after 8 actions
TINY_ACT = ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
            "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1"]


def _config(**kw):
    from lerobot.envs.factory import make_env_config

    import lerobot_env_wamkit  # noqa: F401 - registers the env type

    return make_env_config("wamkit_metaworld", **kw)


def _digest(obs) -> str:
    """:func:`lerobot_env_wamkit.env.observation_digest` of a wamkit (harness) observation."""
    from lerobot_env_wamkit.env import observation_digest

    pixels = {k.removeprefix("observation.images."): v for k, v in obs.items() if k.startswith("observation.images.")}
    return observation_digest({"pixels": pixels, "agent_pos": obs["observation.state"]})


# ---------------------------------------------------------------- discovery, config, seed rule


def test_lerobot_discovers_the_plugin():
    """lerobot imports distributions whose metadata Name starts with ``lerobot_env_``, as a module of
    that name: the Name must survive packaging with its underscores."""
    from lerobot.envs.configs import EnvConfig
    from lerobot.utils.import_utils import register_third_party_plugins

    name = importlib.metadata.distribution("lerobot_env_wamkit").metadata["Name"]
    assert name == "lerobot_env_wamkit"
    register_third_party_plugins()
    assert "lerobot_env_wamkit" in sys.modules
    from lerobot_env_wamkit import WamkitMetaWorldEnv

    assert EnvConfig.get_choice_class("wamkit_metaworld") is WamkitMetaWorldEnv


def test_config_fields():
    cfg = _config(task=TASK, axis=AXIS, level=LEVEL)
    assert cfg.type == "wamkit_metaworld" and cfg.cell == CELL and cfg.tasks == (TASK,) and cfg.fps == 20
    assert {k: (f.type.name, f.shape) for k, f in cfg.features.items()} == {
        "action": ("ACTION", (4,)), "agent_pos": ("STATE", (4,)),
        "pixels/corner": ("VISUAL", (64, 64, 3)), "pixels/gripper": ("VISUAL", (64, 64, 3))}
    assert cfg.features_map == {"action": "action", "agent_pos": "observation.state",
                                "pixels/corner": "observation.images.corner",
                                "pixels/gripper": "observation.images.gripper"}
    assert cfg.gym_kwargs == {"axis": AXIS, "level": LEVEL, "wamkit_seed": 0, "episode_length": 200,
                              "cameras": ("corner", "gripperPOV"), "image_size": (64, 64), "episodes_dir": None,
                              "seed_noise": True}
    from wamkit.runtime.eval.spec import DEFAULT_TASKS

    assert _config(task="demo").tasks == DEFAULT_TASKS
    assert _config(task="demo,pick-place-v3,push-v3").tasks == (*DEFAULT_TASKS, "pick-place-v3")
    clean = _config(axis="clean")
    assert clean.axis == "none" and clean.cell == "clean"
    cams = _config(cameras="topview,gripperPOV", observation_height=32, observation_width=48)
    assert cams.features["pixels/topview"].shape == (32, 48, 3) and "pixels/gripper" in cams.features


@pytest.mark.parametrize("kw, field, allowed", [
    ({"axis": "light", "level": 1}, "env.axis",
     "none, camera, robot_init, language, lighting, background, noise, layout"),
    ({"axis": "lighting"}, "env.level", "1, 2, 3"),  # an axis without a level
    ({"axis": "noise", "level": 4}, "env.level", "1, 2, 3"),
    ({"level": 2}, "env.level", "allowed: 0"),  # a level without an axis
    ({"task": "push-v9"}, "env.task", "'demo' = the 5 demo tasks"),
    ({"task": ""}, "env.task", "a Meta-World v3 task"),
    ({"task": "pick-place-v3", "axis": "language", "level": 1}, "env.task", "reach-v3, push-v3"),
    ({"cameras": "corner,top"}, "env.cameras", "gripperPOV"),
    ({"cameras": "gripper,gripperPOV"}, "env.cameras", "twice"),
    ({"episode_length": 0}, "env.episode_length", ">= 1"),
    ({"wamkit_seed": -1}, "env.wamkit_seed", ">= 0"),
])
def test_bad_values_name_the_field(kw, field, allowed):
    from lerobot_env_wamkit import WamkitEnvConfigError

    with pytest.raises(WamkitEnvConfigError) as e:
        _config(**kw)
    assert str(e.value).startswith(f"{field}:") and allowed in str(e.value)
    if field == "env.task" and "v9" in str(kw):
        assert "assembly-v3" in str(e.value)  # names every allowed task


def test_seed_rule():
    from lerobot_env_wamkit.env import episode_index, scene_seed

    from wamkit.runtime.eval.spec import episode_seed

    assert [episode_index(s) for s in (0, 7, np.int64(1003))] == [0, 7, 1003]
    assert scene_seed(3, TASK, 5) == episode_seed(3, TASK, 5) != scene_seed(3, "reach-v3", 5)
    for bad in (None, -1, 2.5):
        with pytest.raises(ValueError, match="wamkit episode index|needs a seed"):
            episode_index(bad)


# ---------------------------------------------------------------- the same episodes both ways


# lerobot-eval's console script is `lerobot.scripts.lerobot_eval:main`. The child imports that module
# (~30 s of lerobot imports on the shared CPU) while the policy trains, then runs main() on the argv
# it reads from stdin: lerobot's own CLI, started early.
LEROBOT_EVAL = ("import json, sys\n"
                "import lerobot.scripts.lerobot_eval as cli\n"
                "line = sys.stdin.readline()\n"
                "if not line.strip():\n"
                "    sys.exit(3)\n"
                "sys.argv = ['lerobot-eval', *json.loads(line)]\n"
                "sys.exit(cli.main())\n")


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """A tiny ACT (2 steps of lerobot-train), then lerobot-eval (a subprocess) and wamkit's harness
    (this process, meanwhile) on episodes 0 and 1 of push-v3 at lighting-2: the policy folder, both
    sides' per-episode records and lerobot's eval_info.json."""
    from wamkit.runtime.eval.harness import episode_path, evaluate
    from wamkit.runtime.eval.spec import EvalSpec, PolicySpec
    from wamkit.testing.datasets import write_tiny_dataset

    out = tmp_path_factory.mktemp("lerobot-env")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    log_path = out / "lerobot-eval.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen([sys.executable, "-c", LEROBOT_EVAL], cwd=out, env=env, stdin=subprocess.PIPE,
                                stdout=log_file, stderr=subprocess.STDOUT, text=True)
    try:
        spec = importlib.util.spec_from_file_location("train_peers", ROOT / "scripts" / "train_peers.py")
        script = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(script)
        data = write_tiny_dataset(out / "tiny", episodes=2, frames=12, size=(64, 64))
        run = script.train("act", out / "act", data, repo_id="test/tiny", steps=2, batch_size=2, num_workers=0,
                           log_freq=1, save_freq=0, extra=TINY_ACT, quiet=True, timeout=240, threads=1)
        act = Path(run["pretrained_model"])
        argv = [f"--policy.path={act}", "--policy.device=cpu", "--env.type=wamkit_metaworld", f"--env.task={TASK}",
                f"--env.axis={AXIS}", f"--env.level={LEVEL}", f"--env.episode_length={STEPS}",
                f"--env.episodes_dir={out / 'lerobot' / 'episodes'}", "--eval.n_episodes=2", "--eval.batch_size=1",
                "--seed=0", f"--output_dir={out / 'lerobot'}"]
        proc.stdin.write(json.dumps(argv) + "\n")
        proc.stdin.close()
        threads = torch.get_num_threads()
        evaluate(PolicySpec("lerobot", str(act)),
                 EvalSpec(tasks=(TASK,), episodes=2, seed=0, max_steps=STEPS, cells=(CELL,), videos=0),
                 out / "wamkit", workers=0, threads=1, log=lambda m: None)
        assert torch.get_num_threads() == threads
        proc.wait(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    log = log_path.read_text()
    assert proc.returncode == 0, log[-4000:]
    read = lambda p: json.loads(Path(p).read_text())  # noqa: E731
    return {"act": act, "log": log, "info": read(out / "lerobot" / "eval_info.json"),
            "lerobot": [read(out / "lerobot" / "episodes" / CELL / TASK / f"{k:03d}.json") for k in range(2)],
            "wamkit": [read(episode_path(out / "wamkit", CELL, TASK, k)) for k in range(2)]}


def test_lerobot_eval_runs_the_harness_episodes(both):
    assert "Imported third-party plugin: lerobot_env_wamkit" in both["log"]
    ours, theirs = both["lerobot"], both["wamkit"]
    for k, (a, b) in enumerate(zip(ours, theirs)):
        assert a["reset_seed"] == a["episode"] == b["episode"] == k  # lerobot's seed --seed + k = wamkit's episode k
        for f in ("task", "cell", "seed", "instruction", "success", "steps", "actions_sha1"):
            assert a[f] == b[f], (k, f, a[f], b[f])
        assert a["steps"] == STEPS and not a["success"]
    assert ours[0]["actions_sha1"] != ours[1]["actions_sha1"]  # the actions follow the episode's scene
    metrics = both["info"]["per_task"][0]
    assert metrics["task_group"] == TASK
    assert metrics["metrics"]["successes"] == [r["success"] for r in theirs]
    assert both["info"]["overall"]["n_episodes"] == 2


def test_first_observations_are_the_harness_scenes(both):
    """What the policy saw first in lerobot-eval is wamkit's env reset with episode k's seed and the
    perturbation (and not the clean scene)."""
    from wamkit.runtime.eval.envs import MetaWorldEnv
    from wamkit.runtime.eval.perturb import Perturbation
    from wamkit.runtime.sim.metaworld import task_text

    env = MetaWorldEnv(TASK, perturbation=Perturbation(AXIS, LEVEL), max_steps=STEPS)
    try:
        for rec in both["lerobot"]:
            env.perturbation = Perturbation(AXIS, LEVEL)
            assert _digest(env.reset(rec["seed"])) == rec["observation_sha1"]
            assert rec["instruction"] == env.instruction == task_text(TASK)
            env.perturbation = Perturbation()
            assert _digest(env.reset(rec["seed"])) != rec["observation_sha1"]
    finally:
        env.close()


def test_vectorised_envs_get_the_same_episodes(both, tmp_path):
    """Batch 2 (lerobot's own ``rollout`` on the plugin's SyncVectorEnv of two WamkitSuiteEnv; a second
    task's envs wait until its turn): sub-env i gets seed i = wamkit episode i, the same first
    observations as batch 1, and the harness policy's actions up to the rounding of batched
    inference (batch 1 is bit-identical: the test above)."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_policy, make_pre_post_processors
    from lerobot.processor import PolicyProcessorPipeline
    from lerobot.scripts.lerobot_eval import rollout

    from wamkit.runtime.eval.envs import MetaWorldEnv
    from wamkit.runtime.eval.peers import load_peer
    from wamkit.runtime.eval.perturb import Perturbation

    act = both["act"]
    from lerobot_env_wamkit.env import LazySyncVectorEnv

    cfg = _config(task=f"{TASK},reach-v3", axis=AXIS, level=LEVEL, episode_length=STEPS, episodes_dir=str(tmp_path))
    pcfg = PreTrainedConfig.from_pretrained(act)
    pcfg.pretrained_path = act
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        policy = make_policy(pcfg, env_cfg=cfg)
        pre, post = make_pre_post_processors(policy_cfg=pcfg, pretrained_path=str(act),
                                             preprocessor_overrides={"device_processor": {"device": "cpu"}})
        envs = cfg.create_envs(2, use_async_envs=False)
        assert list(envs) == [TASK, "reach-v3"] and list(envs[TASK]) == [0]
        later = envs["reach-v3"][0]  # built when its turn comes, with the first task's spaces
        assert isinstance(later, LazySyncVectorEnv) and later._env is None and later.num_envs == 2
        assert later.single_observation_space == envs[TASK][0].single_observation_space
        later.close()
        vec = envs[TASK][0]
        assert vec.get_attr("seed_noise") == (False, False)  # the noise rule holds for one sub-env only
        try:
            identity = PolicyProcessorPipeline(steps=[])
            out = rollout(vec, policy, identity, identity, pre, post, seeds=[0, 1])
        finally:
            vec.close()
        peer = load_peer(act)  # the harness's policy, its per-episode loop
        env = MetaWorldEnv(TASK, perturbation=Perturbation(AXIS, LEVEL), max_steps=STEPS)
        try:
            harness = []
            for rec in both["wamkit"]:
                obs, acts = env.reset(rec["seed"]), []
                peer.reset()
                for _ in range(STEPS):
                    acts.append(peer.act(obs))
                    obs, _, _ = env.step(acts[-1])
                harness.append(np.stack(acts))
                assert hashlib.sha1(harness[-1].astype(np.float32).tobytes()).hexdigest() == rec["actions_sha1"]
        finally:
            env.close()
    finally:
        torch.set_num_threads(threads)
    assert out["action"].shape == (2, STEPS, 4)
    np.testing.assert_allclose(out["action"].numpy(), np.stack(harness), rtol=1e-4, atol=1e-4)
    for k, first in enumerate(both["lerobot"]):
        rec = json.loads((tmp_path / CELL / TASK / f"{k:03d}.json").read_text())
        assert rec["observation_sha1"] == first["observation_sha1"] and rec["seed"] == first["seed"]
        assert rec["steps"] == STEPS
