"""A second simulator end to end: docs/lerobot.md's Push-T commands, in order, on a real recording —
gym-pusht rolled out by the scripted pusher and written through lerobot's API, trained (tiny,
2 steps), evaluated by wamkit's harness in gym-pusht, exported, and evaluated by the real
``lerobot-eval`` in lerobot's own ``pusht`` env."""

import json
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wamkit.cli import main

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[1]

SHORT = {
    "data": ["--episodes", "1"],
    "train": ["--set", "model.size=tiny", "--set", "model.dims.text_dim=384", "--set", "train.steps=2",
              "--set", "train.batch_size=2", "--set", "train.num_workers=0", "--set", "train.save_every=2"],
    "eval": ["--episodes", "1", "--max-steps", "4", "--workers", "0", "--videos", "0"],
}


def test_the_scripted_pusher_moves_the_block_onto_the_target_better_than_chance():
    from wamkit.runtime.sim.pusht import PushTSim, ScriptedPusher

    sim = PushTSim((32, 32))
    try:
        final = {"pusher": [], "random": []}
        rng = np.random.default_rng(0)
        for seed in range(3):
            pusher = ScriptedPusher()
            for name, act in (("pusher", pusher.act), ("random", lambda o: rng.uniform(0, 512, 2))):
                obs, cov = sim.reset(seed), 0.0
                for _ in range(120):
                    obs, ok, done, info = sim.step(act(obs))
                    cov = info["coverage"]
                    if ok or done:
                        break
                final[name].append(cov)
        assert obs["observation.images.top"].shape == (32, 32, 3) and obs["observation.state"].shape == (2,)
    finally:
        sim.close()
    assert np.mean(final["pusher"]) > np.mean(final["random"]) + 0.2, final


def test_lazy_pusht_observations_are_gym_pushts_own_frames():
    """The eval env renders the top camera only when read, and what it renders is the ``pixels``
    observation gym-pusht itself gives for the same state."""
    from wamkit.runtime.eval.envs import PushTEnv
    from wamkit.runtime.sim.pusht import ScriptedPusher, make_gym_env

    env, ref = PushTEnv(image_size=(32, 32)), make_gym_env((32, 32))
    pusher = ScriptedPusher()
    try:
        obs, (raw, _) = env.reset(4), ref.reset(seed=4)
        for t in range(12):
            if t % 4 == 0:  # read at re-plans only
                assert np.array_equal(obs["observation.images.top"], raw["pixels"]), t
            assert np.array_equal(obs["observation.state"], np.asarray(raw["agent_pos"], dtype=np.float32)), t
            action = pusher.act(obs)
            obs, _, _ = env.step(action)
            raw, *_ = ref.step(np.clip(np.asarray(action, dtype=np.float64), 0.0, 512.0))
        assert env.renders() == 3
    finally:
        env.close()
        ref.close()


def test_the_documented_pusht_path_records_trains_and_evaluates_in_both_evaluators(tmp_path, capsys, monkeypatch):
    from test_doc_commands import override, worked_example

    from wamkit.core.datasets import read_info

    monkeypatch.chdir(tmp_path)
    commands = worked_example("docs/lerobot.md", "tests/test_pusht.py")
    assert [shlex.split(c)[1] for c in commands] == ["data", "train", "eval", "export", "-m"]
    for cmd in commands:
        argv = shlex.split(cmd.replace("path/to/", f"{tmp_path}/"))
        if argv[0] == "wamkit":
            assert main(override(argv[1:], SHORT.get(argv[1], []))) == 0, cmd
            continue
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
        shim = ROOT / ".venv" / "bin" / "lerobot-eval"  # the set-up's lerobot-eval, by the project's interpreter
        exe = [str(shim)] if Path(sys.prefix) == ROOT / ".venv" else [sys.executable, "-m", argv[2]]
        argv = exe + argv[3:] + ["--env.episode_length=4", "--eval.n_episodes=1", "--seed=0",
                                              f"--output_dir={tmp_path / 'lerobot-eval'}"]
        proc = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
        assert proc.returncode == 0, (proc.stdout + proc.stderr)[-4000:]
    out = capsys.readouterr().out

    info = read_info(tmp_path / "pusht")  # written by lerobot's API: another shape than the demo
    assert info.cameras == {"top": (96, 96)} and info.fps == 10
    assert info.vector_width("observation.state") == 2 and info.vector_width("action") == 2
    marker = json.loads((tmp_path / "pusht" / "wamkit_pusht.json").read_text())
    assert marker["episodes"] == 1 and marker["attempts"] >= 1

    run = yaml_config(tmp_path / "runs" / "pusht")
    assert run["cameras"] == ["top"] and (run["num_frames"], run["horizon_s"]) == (17, 1.6)
    (record,) = [json.loads(p.read_text()) for p in (tmp_path / "runs" / "pusht" / "eval-standard").rglob("*.json")
                 if p.parent.name == "pusht"]
    assert record["steps"] == 4 and 0.0 <= record["max_reward"] <= 1.0
    assert "mean max reward per episode: clean" in out

    ev = json.loads((tmp_path / "lerobot-eval" / "eval_info.json").read_text())
    assert ev["overall"]["n_episodes"] == 1 and 0.0 <= ev["overall"]["avg_max_reward"] <= 1.0


def yaml_config(run):
    import yaml

    return yaml.safe_load((run / "config.yaml").read_text())["config"]["data"]
