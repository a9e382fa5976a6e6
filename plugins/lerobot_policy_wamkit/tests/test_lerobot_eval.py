"""The real ``lerobot-eval`` CLI (a subprocess) runs an exported wamkit checkpoint in wamkit's
robustness-suite env (the ``lerobot_env_wamkit`` plugin): both plugins are discovered by
lerobot itself, the episodes are the harness's (same scenes, instructions, step limit), and the
run's numbers land in lerobot's ``eval_info.json``. One seed, one rollout: at ``--eval.batch_size=1``
the env seeds the policy's noise with the episode's seed as wamkit's harness does, so the executed
actions (their SHA-1) are the harness's at batch 1 — and a second episode's differ."""

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.sim

TASK, STEPS, CELL = "push-v3", 6, "lighting-2"  # 6 steps cross the export's re-plan after 4 actions


def test_lerobot_eval_runs_an_exported_wamkit_policy(folder, tmp_path):
    from wamkit.runtime.eval.harness import episode_path, evaluate
    from wamkit.runtime.eval.spec import EvalSpec, PolicySpec

    out = tmp_path / "lerobot"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    argv = [sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={folder}",
            "--env.type=wamkit_metaworld", f"--env.task={TASK}", "--env.axis=lighting", "--env.level=2",
            f"--env.episode_length={STEPS}", "--env.observation_height=32", "--env.observation_width=32",
            f"--env.episodes_dir={out / 'episodes'}", "--eval.n_episodes=2", "--eval.batch_size=1",
            "--eval.use_async_envs=false", "--seed=0", f"--output_dir={out}"]
    proc = subprocess.Popen(argv, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:  # the harness runs the same episodes meanwhile
        evaluate(PolicySpec("wamkit", str(folder), {"replan": 4}),  # the export's n_action_steps
                 EvalSpec(tasks=(TASK,), episodes=2, seed=0, max_steps=STEPS, cells=(CELL,), videos=0),
                 tmp_path / "wamkit", workers=0, threads=1, log=lambda m: None)
        log, _ = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, log[-4000:]
    assert "Imported third-party plugin: lerobot_policy_wamkit" in log
    assert "Imported third-party plugin: lerobot_env_wamkit" in log
    info = json.loads((out / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    sha = []
    for k in range(2):
        ours = json.loads((out / "episodes" / CELL / TASK / f"{k:03d}.json").read_text())
        theirs = json.loads(episode_path(tmp_path / "wamkit", CELL, TASK, k).read_text())
        for f in ("task", "cell", "seed", "instruction", "steps", "actions_sha1"):
            assert ours[f] == theirs[f], (k, f, ours[f], theirs[f])
        assert ours["steps"] == STEPS
        sha.append(ours["actions_sha1"])
    assert sha[0] != sha[1]
