"""Closed-loop evaluation: train/eval observation parity, perturbations, the harness
(resume, refusals, workers), the policy API (lerobot's side: plugins/lerobot_policy_wamkit/tests) — on the real simulator,
a real demo dataset and a real (tiny) trained run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from proc_helpers import descendants

from wamkit.runtime.data import demo
from wamkit.core.simulators import SimEnv
from wamkit.runtime.eval.envs import MetaWorldEnv
from wamkit.runtime.eval.harness import EvalError, EvalSpec, PolicySpec, episode_path, evaluate
from wamkit.runtime.eval.perturb import AXES, Perturbation
from wamkit.runtime.eval.policy import WamPolicy
from wamkit.runtime.eval.protocol import PolicyError

pytestmark = pytest.mark.sim

SIZE = (32, 32)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    out = tmp_path_factory.mktemp("demo") / "push"
    return demo.build_demo_dataset(out, tasks=("push-v3",), episodes=2, seed=0, image_size=SIZE, progress=False)


@pytest.fixture(scope="module")
def run(data, tmp_path_factory):
    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.trainer import Trainer

    tmp = tmp_path_factory.mktemp("run")
    overlay = {"model": {"size": "tiny", "dims": {"text_dim": 384}},
               "data": {"datasets": [{"root": str(data), "repo_id": demo.REPO_ID}], "image_size": list(SIZE),
                        "num_frames": 9, "video_stride": 2},
               "train": {"steps": 2, "batch_size": 2, "save_every": 2, "log_every": 1, "num_workers": 0,
                         "run_dir": str(tmp)}}
    path = tmp / "overlay.yaml"
    path.write_text(yaml.safe_dump(overlay))
    run = tmp / "tiny"
    Trainer(resolve("fast-wam", [path]), run, log=lambda m: None).train()
    return run


def _frames(data):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(demo.REPO_ID, root=data)


def _uint8(chw: torch.Tensor) -> np.ndarray:
    return (chw.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)


def test_env_reproduces_a_recorded_episode(data):
    """The eval env renders and steps exactly as the demo was recorded (same seed -> same scene)."""
    marker = demo.read_marker(data)
    ds = _frames(data)
    first = ds[0]
    env = MetaWorldEnv("push-v3", image_size=SIZE)
    try:
        obs = env.reset(marker["episode_seeds"][0]["seed"])
        for cam in ("corner", "gripper"):
            recorded = _uint8(first[f"observation.images.{cam}"]).astype(np.float32)
            live = obs[f"observation.images.{cam}"].astype(np.float32)
            assert live.shape == recorded.shape
            assert np.abs(live - recorded).mean() < 6.0, cam  # AV1 is lossy; a wrong camera/flip is ~40
            flipped = live[::-1, ::-1]
            assert np.abs(flipped - recorded).mean() > np.abs(live - recorded).mean()
        for t in range(10):
            row = ds[t]
            np.testing.assert_allclose(obs["observation.state"], row["observation.state"].numpy(), atol=1e-6)
            obs, _, _ = env.step(row["action"].numpy())
    finally:
        env.close()


def test_policy_inputs_equal_training_inputs(data, run):
    """An observation of frame t gives the model exactly what the training window of frame t gave it."""
    from wamkit.runtime.data.windows import Source, WindowDataset
    from wamkit.runtime.train.pipeline import BatchEncoder

    policy = WamPolicy(run)
    cfg = policy.config
    windows = WindowDataset(cfg.data, [Source(data, demo.REPO_ID)], policy.normalizer)
    raw = _frames(data)
    for index in (0, 7):
        item, frame = windows[index], raw[index]
        obs = {f"observation.images.{c}": _uint8(frame[f"observation.images.{c}"]) for c in cfg.data.cameras}
        obs["observation.state"] = frame["observation.state"].numpy()
        images, state = policy.observation_batch(obs, policy.cameras)
        ref, text, proprio = policy.inputs(images, state, [item["task"]])
        want = policy.codec.encode(item["video"][None, :, :1])
        assert torch.equal(ref, want)
        assert torch.equal(proprio[0], item["proprio"])
        enc = BatchEncoder(cfg, torch.device("cpu"), policy.model.asm)
        assert torch.equal(text[0], enc.prompt(item["prompt"]))
    # the prompts came from the text cache training filled: the text encoder was never loaded
    assert policy.encoders._text is None
    unseen = f"a task no run has seen ({os.urandom(6).hex()})"  # in no earlier run's cache either
    fresh = policy.prompt(unseen)  # a miss builds the encoder
    assert policy.encoders._text is not None
    text = cfg.data.prompt_template.format(task=unseen)
    assert torch.equal(fresh, policy.encoders.text.encode([text])[0][0])


def test_perturbations_are_deterministic_and_restored():
    env = MetaWorldEnv("push-v3", image_size=SIZE)
    try:
        clean = dict(env.reset(11))  # dict(): every image rendered now, kept past the next reset
        for axis in AXES:
            env.perturbation = Perturbation(axis, 2)
            a = dict(env.reset(11))
            b = dict(env.reset(11))
            for k in a:
                assert np.array_equal(a[k], b[k]) if k != "task" else a[k] == b[k], (axis, k)
            changed = [k for k in a if not (a[k] == clean[k] if k == "task" else np.array_equal(a[k], clean[k]))]
            expect = {"camera": "observation.images.corner", "lighting": "observation.images.corner",
                      "background": "observation.images.corner", "noise": "observation.images.gripper",
                      "robot_init": "observation.state", "layout": "observation.environment_state",
                      "language": "task"}[axis]
            assert expect in changed, (axis, changed)
            other = env.reset(12)
            assert not np.array_equal(other["observation.images.corner"], a["observation.images.corner"])
        env.perturbation = Perturbation()
        again = dict(env.reset(11))
        for k in clean:
            assert (again[k] == clean[k]) if k == "task" else np.array_equal(again[k], clean[k]), k
    finally:
        env.close()
    with pytest.raises(ValueError, match="axis 'fog' is not one of"):
        Perturbation("fog", 1)
    with pytest.raises(ValueError, match="level 7"):
        Perturbation.parse("camera-7")


def test_envs_of_a_task_share_one_renderer_and_each_renders_its_own_perturbed_scene():
    """Envs of one task and size in a process share one GL / MuJoCo render context (built from the
    first env's model) and a model compiled once; each still renders its own scene edits exactly as
    a renderer of its own would, and the shared renderer goes with the last env."""
    import mujoco

    from wamkit.runtime.sim import metaworld as mw

    cells = ("clean", "lighting-2", "background-2", "camera-2")
    envs = [MetaWorldEnv("push-v3", image_size=SIZE, perturbation=Perturbation.parse(c)) for c in cells]
    try:
        assert len({id(e.sim.rgb) for e in envs}) == 1
        for i, env in enumerate(envs):
            obs = env.reset(5 + i)
            own = mujoco.Renderer(env.sim.model, *SIZE)  # what the env rendered before renderers were shared
            try:
                for cam, key in (("corner", "observation.images.corner"), ("gripperPOV", "observation.images.gripper")):
                    own.update_scene(env.sim.data, camera=cam)
                    assert np.array_equal(obs[key], mw.orient(cam, own.render())), (cells[i], cam)
            finally:
                own.close()
        first = envs[0].sim.model
        fresh = mujoco.MjModel.from_xml_path(envs[0].sim.env.unwrapped.fullpath)
        assert np.array_equal(first.geom_size, fresh.geom_size) and np.array_equal(first.mesh_vert, fresh.mesh_vert)
        assert first is not envs[1].sim.model  # a copy per env: scene edits stay in their env
    finally:
        for env in envs:
            env.close()
    assert not [k for k in mw._RENDERERS if k[1] == "push-v3"]


def test_goal_variations_come_back_from_the_cache_as_mt1_samples_them(tmp_path, monkeypatch):
    import pickle

    import metaworld

    from wamkit.runtime.sim.metaworld import goal_variations

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path))
    ref = [pickle.loads(t.data) for t in metaworld.MT1("push-v3", seed=3).train_tasks]
    sampled = goal_variations("push-v3", 3)  # sampled and stored
    (stored,) = (tmp_path / "metaworld").glob("push-v3-seed3-*.json")
    cached = goal_variations("push-v3", 3)  # rebuilt from the JSON
    for tasks in (sampled, cached):
        got = [pickle.loads(t.data) for t in tasks]
        assert [t.env_name for t in tasks] == ["push-v3"] * 50 and len(got) == len(ref)
        for a, b in zip(got, ref):
            assert a.keys() == b.keys() and a["rand_vec"].dtype == b["rand_vec"].dtype
            assert all(np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else a[k] == b[k] for k in a)
    stored.write_text("{torn")  # a damaged entry is sampled again, not trusted
    assert [pickle.loads(t.data)["rand_vec"].tolist() for t in goal_variations("push-v3", 3)] == [
        r["rand_vec"].tolist() for r in ref]


def test_a_camera_renders_when_read_and_a_frame_of_a_past_step_is_refused():
    import pickle

    from wamkit.core.observation import LazyObservation, StaleObservation

    env = MetaWorldEnv("push-v3", image_size=SIZE)
    eager = MetaWorldEnv("push-v3", image_size=SIZE, lazy=False)
    try:
        obs, want = env.reset(3), eager.reset(3)
        assert isinstance(obs, LazyObservation) and env.clock.renders == 0
        assert list(obs) == list(want) and len(obs) == 5 and "observation.images.corner" in obs
        assert obs.pending() == ["observation.images.corner", "observation.images.gripper"]
        assert obs["observation.state"].shape == (4,) and env.clock.renders == 0  # state needs no render
        assert np.array_equal(obs["observation.images.corner"], want["observation.images.corner"])
        assert env.clock.renders == 1 and obs.pending() == ["observation.images.gripper"]
        obs["observation.images.corner"]
        assert env.clock.renders == 1  # rendered once, kept
        plain = dict(obs)  # copying reads every image
        assert type(plain) is dict and env.clock.renders == 2 and obs.pending() == []
        assert np.array_equal(plain["observation.images.gripper"], want["observation.images.gripper"])
        action = np.array([0.5, 0.0, 0.0, 0.0], dtype=np.float32)
        unread, _, _ = env.step(action)
        eager.step(action)
        env.step(action)  # nobody read the previous step's images: nothing rendered
        eager.step(action)
        assert env.clock.renders == 2 and eager.clock.renders == 6
        with pytest.raises(StaleObservation, match="before its env stepped"):
            unread["observation.images.corner"]
        assert unread["task"] == "push the puck to the goal"  # values known at the step stay readable
        last, _, _ = env.step(action)
        same, _, _ = eager.step(action)
        env.close()  # the last observation is rendered on close, so it outlives its env
        assert np.array_equal(last["observation.images.gripper"], same["observation.images.gripper"])
        back = pickle.loads(pickle.dumps(last))
        assert type(back) is dict and np.array_equal(back["observation.images.corner"], same["observation.images.corner"])
    finally:
        env.close()
        eager.close()


def _replay(policy, task, cell, episode, seed, max_steps, lazy):
    from wamkit.runtime.eval.episode import run_episode

    env = MetaWorldEnv(task, image_size=tuple(getattr(policy, "image_size", (64, 64))),
                       perturbation=Perturbation.parse(cell), max_steps=max_steps, lazy=lazy)
    try:
        return run_episode(policy, env, task, cell, episode, seed, max_steps, False)[0]
    finally:
        env.close()


def test_the_committed_expert_unit_replays_bit_for_bit():
    """Episodes of ``benchmarks/results/expert`` (one per cell of the committed robustness suite),
    run again with lazy observations: the same actions, steps and outcome as committed."""
    from wamkit.runtime.eval.envs import MetaWorldExpert

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "expert" / "episodes.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    tasks = sorted({r["task"] for r in rows})
    chosen = {}
    for r in sorted(rows, key=lambda r: (r["cell"], r["steps"])):  # the shortest, of a task chosen per cell
        cells = sorted({x["cell"] for x in rows})
        if r["cell"] not in chosen and r["task"] == tasks[cells.index(r["cell"]) % len(tasks)]:
            chosen[r["cell"]] = r
    assert len(chosen) == 15
    from wamkit.runtime.eval.episode import run_episode

    envs = {}  # one per task, set to each cell in turn (as the harness reuses them)
    try:
        for cell, r in chosen.items():
            if r["task"] not in envs:
                envs[r["task"]] = (MetaWorldExpert(r["task"]), MetaWorldEnv(r["task"], image_size=(64, 64), max_steps=150))
            policy, env = envs[r["task"]]
            env.perturbation = Perturbation.parse(cell)
            got, _ = run_episode(policy, env, r["task"], cell, r["episode"], r["seed"], 150, False)
            assert got["renders"] == 0  # the expert reads the simulator's state only
            assert (got["actions_sha1"], got["steps"], got["success"], got["instruction"]) == \
                   (r["actions_sha1"], r["steps"], r["success"], r["instruction"]), (cell, r["task"], r["episode"])
    finally:
        for _, env in envs.values():
            env.close()


def test_lazy_observations_give_a_wam_the_episodes_of_rendering_every_step(run):
    """Bit-identical rollouts of a trained policy in the cells whose images differ (pixel noise
    drawn per step, cameras, lighting), lazily and rendering after every step."""
    policy = WamPolicy(run, replan=4)
    for cell in ("clean", "noise-3", "camera-3", "lighting-1"):
        lazy = _replay(policy, "push-v3", cell, 0, 77, 14, lazy=True)
        eager = _replay(policy, "push-v3", cell, 0, 77, 14, lazy=False)
        assert lazy["actions_sha1"] == eager["actions_sha1"] and lazy["steps"] == eager["steps"] == 14, cell
        assert lazy["renders"] == 2 * 4 and eager["renders"] == 2 * 15  # re-plans at 0, 4, 8, 12; every step


def test_policy_replans_every_k_steps_and_ensembles(run):
    policy = WamPolicy(run, replan=3)
    env = MetaWorldEnv("push-v3", image_size=SIZE)
    try:
        obs = env.reset(5)
        torch.manual_seed(0)
        policy.reset()
        first = []
        for _ in range(7):
            a = policy.act(obs)
            assert a.dtype == np.float32 and a.shape == (4,) and np.isfinite(a).all()
            first.append(a)
        assert len(policy.replan_ms) == 3  # steps 0, 3, 6
        torch.manual_seed(0)
        policy.reset()
        assert all(np.array_equal(policy.act(obs), x) for x in first)  # same seed, same observation

        ens = WamPolicy(run, replan=1, ensemble=0.5)
        torch.manual_seed(1)
        ens.reset()
        ens.act(obs)
        c0 = ens.queue._chunks[0][1].copy()
        got = ens.act(obs)
        c1 = ens.queue._chunks[1][1]
        w = np.exp(-0.5 * np.arange(2))
        np.testing.assert_allclose(got, (w[0] * c0[1] + w[1] * c1[0]) / w.sum(), rtol=1e-6)
        with pytest.raises(PolicyError, match="observation.images.gripper"):
            policy.reset()
            policy.act({k: v for k, v in obs.items() if k != "observation.images.gripper"})
    finally:
        env.close()
    with pytest.raises(PolicyError, match="between 1 and the action horizon"):
        WamPolicy(run, replan=99)
    with pytest.raises(PolicyError, match="not a wamkit run directory"):
        WamPolicy(run / "nope")


def test_trainer_compiles_every_block_and_the_policy_compiles_its_sampler_without_a_break(data, run, tmp_path):
    """``train.compile`` reaches every transformer block of the real model (numerics against
    eager: ``test_compiled.py``); ``compile=True`` turns the cached sampling into two whole graphs
    (prefill, denoising step) with no graph break, whose chunks equal eager ones."""
    from torch._dynamo.utils import counters

    from wamkit.core.config.presets import resolve
    from wamkit.runtime import compiled
    from wamkit.runtime.train.trainer import Trainer

    if compiled.compiler_problem("cpu"):
        pytest.skip(compiled.compiler_problem("cpu"))
    policy, eager = WamPolicy(run, compile=True), WamPolicy(run)
    assert policy.model._compiled_sampler is not None and eager.model._compiled_sampler is None
    obs = _first(21)
    gen = lambda: [torch.Generator().manual_seed(3)]  # noqa: E731
    want = eager.plan_many([obs], gen())[0]
    counters.clear()
    for _ in range(3):  # eager (fills the memos), compiling, compiled
        got = policy.plan_many([obs], gen())[0]
        np.testing.assert_allclose(got, want, atol=1e-5)
    assert not counters["graph_break"], dict(counters["graph_break"])
    assert counters["stats"]["unique_graphs"] == 2  # the prefill and the step, each once
    with torch.no_grad():  # new weights in place (a reloaded checkpoint): the graphs read them, not a copy
        for m in (policy.model, eager.model):
            m.action_expert.head.bias.add_(0.5)
            m.backbone.blocks[0].ffn[0].weight.mul_(1.5)
    changed = eager.plan_many([obs], gen())[0]
    assert not np.allclose(changed, want, atol=1e-3)
    np.testing.assert_allclose(policy.plan_many([obs], gen())[0], changed, atol=1e-5)
    layers = policy.model.config.model.dims.num_layers
    overlay = yaml.safe_load((run / "config.yaml").read_text())["config"]
    said = []
    trainer = Trainer(resolve("fast-wam", sets=[f"train.run_dir={tmp_path}", "train.compile=true",
                                                f"data.datasets=[{{root: '{data}', repo_id: {demo.REPO_ID}}}]",
                                                "model.size=tiny", "model.dims.text_dim=384",
                                                f"data.image_size={list(SIZE)}", "data.num_frames=9",
                                                "data.video_stride=2", "train.num_workers=0"]),
                      tmp_path / "compiled", log=said.append)
    try:
        assert overlay["model"]["dims"] == trainer.cfg.model.dims.model_dump(mode="json")
        assert all(b._compiled_call_impl is not None for b in compiled.regions(trainer.model))
        assert any(f"train.compile: {2 * layers} blocks" in m for m in said)
    finally:
        trainer.close()


def test_harness_writes_results_resumes_and_refuses(tmp_path):
    out = tmp_path / "expert"
    spec = EvalSpec(tasks=("push-v3",), episodes=2, max_steps=150, cells=("clean", "noise-1"), videos=1)
    s = evaluate(PolicySpec("expert"), spec, out, log=lambda m: None)
    assert s["episodes"] == 4 and s["throughput"]["episodes_run"] == 4
    assert s["cells"]["clean"]["success"] == 1.0  # the scripted expert solves push
    rec = json.loads(episode_path(out, "noise-1", "push-v3", 1).read_text())
    assert {"seed", "success", "steps", "latency_ms", "instruction"} <= set(rec)
    assert rec["seed"] == json.loads(episode_path(out, "clean", "push-v3", 1).read_text())["seed"]  # paired cells
    assert (out / "summary.md").read_text().count("|") > 10 and (out / "robustness.png").stat().st_size > 0
    import cv2

    cap = cv2.VideoCapture(str(out / "videos" / "clean__push-v3__000.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == json.loads(episode_path(out, "clean", "push-v3", 0).read_text())["steps"] + 1
    cap.release()

    keep = episode_path(out, "clean", "push-v3", 0)
    mtime = keep.stat().st_mtime_ns
    episode_path(out, "noise-1", "push-v3", 0).unlink()
    s2 = evaluate(PolicySpec("expert"), spec, out, log=lambda m: None)
    assert s2["throughput"]["episodes_run"] == 1 and s2["episodes"] == 4
    assert keep.stat().st_mtime_ns == mtime  # a finished episode is never rerun
    more = EvalSpec(tasks=("push-v3",), episodes=3, max_steps=150, cells=("clean",))
    assert evaluate(PolicySpec("expert"), more, out, log=lambda m: None)["throughput"]["episodes_run"] == 1
    with pytest.raises(EvalError, match=r"spec.max_steps: 150 -> 50"):
        evaluate(PolicySpec("expert"), EvalSpec(tasks=("push-v3",), episodes=2, max_steps=50), out, log=lambda m: None)


class _Recording:
    """An env that remembers the actions it was given."""

    def __init__(self, env):
        self.env, self.actions = env, []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action):
        self.actions.append(np.asarray(action).copy())
        return self.env.step(action)


def test_lockstep_replans_episodes_together_and_each_gets_its_own_rollout(run):
    from wamkit.runtime.eval.episode import run_episode, run_lockstep

    policy = WamPolicy(run, replan=4)
    jobs = [{"task": "push-v3", "cell": "clean", "episode": k, "seed": 100 + k, "record": k == 0} for k in range(3)]
    alone = []
    for j in jobs:
        env = _Recording(MetaWorldEnv("push-v3", image_size=SIZE))
        rec, _ = run_episode(policy, env, j["task"], j["cell"], j["episode"], j["seed"], 12, False)
        alone.append((rec, env.actions))
        env.close()
    envs, results, calls = {}, {}, []
    policy.replan_ms.clear()
    plan_many = policy.plan_many
    policy.plan_many = lambda obs, gens, pad_to=0: calls.append(len(obs)) or plan_many(obs, gens, pad_to)

    def env_for(job):
        envs[job["episode"]] = _Recording(MetaWorldEnv("push-v3", image_size=SIZE))
        return envs[job["episode"]]

    todo = iter(jobs)
    run_lockstep(policy, lambda: next(todo, None), env_for, lambda j, e: e.close(), 2, 12,
                 lambda job, rec, frames: results.setdefault(job["episode"], (rec, frames)))
    # episodes 0 and 1 re-plan together at steps 0, 4, 8; episode 2 starts when a slot frees
    # at a multiple of `replan` (tick 12) and re-plans alone
    assert calls == [2, 2, 2, 1, 1, 1]
    assert [results[k][0]["latency_ms"]["batch_mean"] for k in range(3)] == [2, 2, 1]
    assert len(results[0][1]) == 13 and results[1][1] == []  # frames only where recorded
    for k, (rec, actions) in enumerate(alone):
        got = envs[k].actions
        assert len(got) == len(actions) == 12 and results[k][0]["steps"] == rec["steps"]
        np.testing.assert_allclose(np.stack(got), np.stack(actions), atol=1e-4)  # its own noise, as alone
    assert not np.allclose(envs[0].actions[0], envs[1].actions[0], atol=1e-3)  # seeds differ, noise differs

    # padded to the slot count, an episode's chunk is bit-equal in any company and position
    obs = [_first(10 + i) for i in range(3)]
    gen = lambda i: torch.Generator().manual_seed(i)  # noqa: E731
    alone = policy.plan_many([obs[0]], [gen(0)], pad_to=4)[0]
    for company in ([0, 1, 2], [2, 0], [1, 2, 0]):
        got = policy.plan_many([obs[i] for i in company], [gen(i) for i in company], pad_to=4)[company.index(0)]
        assert np.array_equal(got, alone), company
    assert not np.array_equal(policy.plan_many([obs[0]], [gen(5)], pad_to=4)[0], alone)


def _first(seed):
    env = MetaWorldEnv("push-v3", image_size=SIZE)
    try:
        return env.reset(seed)
    finally:
        env.close()


class _FakeEnv(SimEnv):
    """Succeeds at step ``length``; counts what the harness does to it."""

    instruction = "fake"

    def __init__(self, length):
        self.length, self.t, self.released = length, 0, 0

    def reset(self, seed, episode=0):
        self.t = 0
        return {"observation.state": np.zeros(4, np.float32)}

    def step(self, action):
        self.t += 1
        return {"observation.state": np.zeros(4, np.float32)}, self.t >= self.length, False


class _FakePlanner:
    name, replan, ensemble = "fake", 4, None

    def __init__(self, fail_at=None):
        self.calls, self.pads, self.fail_at = [], [], fail_at

    def plan_many(self, obs, gens, pad_to=0):
        self.calls.append(len(obs))
        self.pads.append(pad_to)
        if len(self.calls) == self.fail_at:
            raise PolicyError("bad observation")
        return [np.zeros((16, 4), np.float32)] * len(obs)


def _lockstep(planner, lengths, slots=2, pad_to=None):
    from wamkit.runtime.eval.episode import run_lockstep

    jobs = iter([{"task": "t", "cell": "clean", "episode": k, "seed": k, "length": n} for k, n in enumerate(lengths)])
    envs, done, current = {}, {}, []

    def env_for(job):
        envs[job["episode"]] = _FakeEnv(job["length"])
        return envs[job["episode"]]

    def release(job, env):
        env.released += 1

    try:
        run_lockstep(planner, lambda: next(jobs, None), env_for, release, slots, 50,
                     lambda job, rec, frames: done.setdefault(job["episode"], rec), current, pad_to=pad_to)
    except PolicyError:
        pass
    return envs, done, current


def test_lockstep_refills_in_phase_with_mixed_episode_lengths():
    planner = _FakePlanner()
    envs, done, _ = _lockstep(planner, [6, 10, 3, 9, 2, 5])
    # slots refill only where the running episodes re-plan, so every call re-plans both slots:
    # 0+1 at steps 0 and 4; 2 joins 1 at step 8; 3+4 start together at 11; 5 joins 3 at 15
    assert planner.calls == [2, 2, 2, 2, 2, 2] and set(planner.pads) == {2}
    fewer = _FakePlanner()
    _lockstep(fewer, [6, 10, 3], slots=2, pad_to=8)  # fewer episodes at once, the same arithmetic
    assert fewer.calls == [2, 2, 2] and set(fewer.pads) == {8}
    assert [done[k]["steps"] for k in range(6)] == [6, 10, 3, 9, 2, 5] and all(done[k]["success"] for k in done)
    assert all(e.released == 1 for e in envs.values())


def test_a_failing_replan_names_its_episodes_and_releases_every_env():
    planner = _FakePlanner(fail_at=3)
    envs, done, current = _lockstep(planner, [6, 10, 3, 9])
    assert planner.calls == [2, 2, 2] and sorted(done) == [0]  # the third call (episodes 1 and 2) fails
    assert [j["episode"] for j in current] == [1, 2]
    assert all(e.released == 1 for e in envs.values())  # the two running envs went back to the pool


def test_workers_give_the_same_episodes_and_a_changed_checkpoint_is_refused(run, tmp_path):
    spec = EvalSpec(tasks=("push-v3",), episodes=2, max_steps=20, videos=0)
    pol = PolicySpec("wamkit", str(run), {"replan": 4})
    a = evaluate(pol, spec, tmp_path / "a", workers=0, threads=1, log=lambda m: None)
    b = evaluate(pol, spec, tmp_path / "b", workers=2, threads=1, log=lambda m: None)
    assert a["episodes"] == b["episodes"] == 2
    for k in range(2):
        ra = json.loads(episode_path(tmp_path / "a", "clean", "push-v3", k).read_text())
        rb = json.loads(episode_path(tmp_path / "b", "clean", "push-v3", k).read_text())
        assert (ra["actions_sha1"], ra["steps"], ra["success"]) == (rb["actions_sha1"], rb["steps"], rb["success"])
    assert a["latency_ms"]["replan_mean"] > 0
    c = evaluate(pol, spec, tmp_path / "c", workers=1, threads=1, log=lambda m: None, batch=2)  # lockstep
    assert c["throughput"]["batch"] == 2
    for k in range(2):
        ra = json.loads(episode_path(tmp_path / "a", "clean", "push-v3", k).read_text())
        rc = json.loads(episode_path(tmp_path / "c", "clean", "push-v3", k).read_text())
        assert (rc["steps"], rc["success"], rc["seed"]) == (ra["steps"], ra["success"], ra["seed"])
        assert rc["latency_ms"]["batch_mean"] == 2 and rc["latency_ms"]["replans"] == ra["latency_ms"]["replans"]
    with pytest.raises(EvalError, match=r"policy.batch: 2 -> 1\) \(resume with the same --batch\)"):
        evaluate(pol, spec, tmp_path / "c", log=lambda m: None)  # the batch enters the arithmetic
    assert evaluate(pol, spec, tmp_path / "c", log=lambda m: None, batch=2)["episodes"] == 2  # resumes

    from safetensors.torch import load_file, save_file

    from wamkit.runtime.train.checkpoint import latest

    from wamkit.core.runs import CHECKSUMS_FILE, write_checksums

    weights = latest(run) / "model.safetensors"
    sums = weights.parent / CHECKSUMS_FILE
    original, original_sums = weights.read_bytes(), sums.read_bytes()
    try:
        sd = load_file(str(weights))
        name = next(iter(sd))
        sd[name] = sd[name] + 1
        save_file(sd, str(weights))
        with pytest.raises(EvalError, match="model.safetensors: its content differs from the sha256"):
            evaluate(pol, spec, tmp_path / "a", log=lambda m: None)  # weights edited in place: the checksum
        write_checksums(weights.parent)  # other weights, written as a checkpoint is: the results folder's policy
        with pytest.raises(EvalError, match="policy.sha256"):
            evaluate(pol, spec, tmp_path / "a", log=lambda m: None)
    finally:
        weights.write_bytes(original)
        sums.write_bytes(original_sums)
    with pytest.raises(EvalError, match="policy.options"):
        evaluate(PolicySpec("wamkit", str(run), {"replan": 2}), spec, tmp_path / "a", log=lambda m: None)


def test_load_policy_and_cli(run, tmp_path):
    import wamkit

    p = wamkit.load_policy(run, replan=2)
    assert p.name == "fast-wam" and p.cameras == ["corner", "gripper"] and p.image_size == SIZE
    exe = Path(sys.executable).with_name("wamkit")
    bad = subprocess.run([str(exe), "eval", "--checkpoint", str(tmp_path / "missing")], capture_output=True, text=True)
    assert bad.returncode == 2 and "neither a wamkit run" in bad.stderr
    bad = subprocess.run([str(exe), "eval", "--checkpoint", "expert", "--levels", "4"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--levels" in bad.stderr
    ok = subprocess.run([str(exe), "eval", "--checkpoint", "expert", "--tasks", "reach-v3", "--episodes", "1",
                         "--suite", "robustness", "--axes", "language", "--levels", "3", "--workers", "0",
                         "--out", str(tmp_path / "cli")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    assert "| language |" in ok.stdout and "episodes/min" in ok.stdout
    rec = json.loads(episode_path(tmp_path / "cli", "language-3", "reach-v3", 0).read_text())
    assert rec["instruction"] != demo.task_text("reach-v3")


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_a_killed_evaluation_leaves_no_workers_and_resumes(tmp_path):
    # many episodes: the expert renders nothing (lazy observations), 40 would all end before the kill
    _kill_midway(tmp_path / "killed", "PolicySpec('expert')", "videos=0", episodes=2000)


def test_a_killed_lockstep_evaluation_leaves_no_workers(run, tmp_path):
    """One worker, two slots, three recorded episodes: the first two end together, the worker
    takes the third and the end of the jobs, and the parent is killed. The worker must notice
    within a step: finishing the episode and exiting would block on flushing its frames (more
    than a pipe holds) to a queue nobody reads."""
    _kill_midway(tmp_path / "killed", f"PolicySpec('wamkit', {str(run)!r}, {{'replan': 4}})", "videos=3",
                 episodes=3, workers=1, batch=2)


def _kill_midway(out, policy: str, videos: str, episodes: int = 40, workers: int = 2, batch: int = 1):
    import signal
    import time

    code = ("from wamkit.runtime.eval.harness import EvalSpec, PolicySpec, evaluate\n"
            f"evaluate({policy}, EvalSpec(tasks=('push-v3',), episodes={episodes}, max_steps=150, {videos}), "
            f"{str(out)!r}, workers={workers}, threads=1, batch={batch})\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # under a loaded CI machine (the suite's other multi-process tests beside this one), the workers'
    # start-up alone took more than two minutes once: wait for the first episode, however long, up to 5
    start = time.time()
    while time.time() < start + 300 and not list((out / "episodes").glob("*/*/*.json")) and proc.poll() is None:
        time.sleep(0.5)
    kids, exited = descendants(proc.pid), proc.poll()
    wrote, waited = bool(list((out / "episodes").glob("*/*/*.json"))), time.time() - start
    proc.send_signal(signal.SIGKILL)  # before any assertion: a failed test leaves no evaluation running
    proc.wait()
    assert kids, f"no worker processes found (the evaluation exited with {exited})"
    assert wrote, f"no episode written in {waited:.0f} s"
    deadline = time.time() + 30
    while time.time() < deadline and any(_alive(k) for k in kids):
        time.sleep(0.5)
    left = [k for k in kids if _alive(k)]
    for k in left:
        os.kill(k, signal.SIGKILL)
    assert not left, f"workers outlived the killed evaluation: {left}"
    done = len(list((out / "episodes").glob("*/*/*.json")))
    assert 0 < done < episodes
    for p in (out / "episodes").glob("*/*/*.json"):
        json.loads(p.read_text())  # every result on disk is complete (atomic writes)


def test_libero_env_without_the_package_is_a_clear_error(tmp_path):
    pytest.importorskip("wamkit.runtime.eval.libero")
    from wamkit.runtime.eval.libero import LiberoUnavailable, _import_libero

    try:
        _import_libero()
        pytest.skip("LIBERO is installed here")
    except LiberoUnavailable:
        pass
    exe = Path(sys.executable).with_name("wamkit")
    r = subprocess.run([str(exe), "eval", "--checkpoint", "expert", "--env", "libero", "--tasks", "libero_goal/0",
                        "--out", str(tmp_path / "lib")], capture_output=True, text=True)
    assert r.returncode == 2 and "--env libero" in r.stderr and "not installed" in r.stderr, r.stderr
    from wamkit.core.registry import simulator

    with pytest.raises(ValueError, match=r"'libero_goal', '3': give <suite>/<task id>"):
        simulator("libero").check_tasks(["libero_goal/3", "libero_goal", "3"])  # needs no package
    with pytest.raises(ValueError, match=r"unknown LIBERO suite 'spatial' \(did you mean 'libero_spatial'\?\)"):
        simulator("libero").check_tasks(["spatial/1"])
    with pytest.raises(ValueError, match="axis 'fog'"):  # unknown cells are refused before anything runs
        evaluate(PolicySpec("expert"), EvalSpec(env="metaworld", tasks=("push-v3",), episodes=1,
                                                cells=("clean", "fog-1")), tmp_path / "x", log=lambda m: None)
    assert not (tmp_path / "x").exists()


def test_episode_videos_are_h264_that_browsers_play(tmp_path):
    """The harness's MP4s (and `wamkit imagine`'s, the same writer) are H.264 yuv420p, every frame
    there, odd sizes padded to even, upscaled by nearest pixels."""
    import av

    from wamkit.runtime.eval.harness import write_video

    frames = [np.full((7, 5, 3), 30 * i, np.uint8) for i in range(6)]
    write_video(tmp_path / "v.mp4", frames, fps=20, scale=3)
    with av.open(str(tmp_path / "v.mp4")) as box:
        stream = box.streams.video[0]
        assert stream.codec_context.name == "h264" and stream.codec_context.pix_fmt == "yuv420p"
        decoded = [f.to_ndarray(format="rgb24") for f in box.decode(stream)]
    assert len(decoded) == 6 and decoded[0].shape == (22, 16, 3)  # 21 x 15 padded to even
    assert abs(int(decoded[4][10, 7, 0]) - 120) <= 3  # the colour survives the encoding
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no temp file left
