"""Simulators are plugins: the built-ins and a third party's (the test plugin's ``point-reach``) are
listed, validated where they are registered, checked by the contract suite and run by ``wamkit eval``."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wamkit
from wamkit.core.registry import PluginError, load_registry, registry
from wamkit.core.simulators import Simulator
from wamkit.testing import contract_results

WAMKIT = shutil.which("wamkit") or str(Path(sys.executable).with_name("wamkit"))
PLAIN_ENV = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}


def test_the_registry_holds_the_builtin_and_the_plugin_simulators():
    reg = registry()
    assert {"metaworld", "pusht", "libero", "point-reach"} <= set(reg.names("simulator"))
    assert reg.entry("simulator", "point-reach").plugin == "testplugin"
    assert reg.entry("simulator", "metaworld").plugin == "wamkit.runtime.eval.simulators"
    mw = reg.get("simulator", "metaworld")
    assert mw.perturbable and mw.lockstep and mw.action_dim == 4
    assert not reg.get("simulator", "libero").lockstep


def _broken(**attrs):
    from wamkit_testplugin.sim import PointReach

    return type("Broken", (PointReach,), {"name": "broken-sim", **attrs})


@pytest.mark.parametrize("attrs, message", [
    ({"action_dim": 0}, "action_dim must be a positive int"),
    ({"default_tasks": ["a"]}, "default_tasks must be a non-empty tuple"),
    ({"default_tasks": ()}, "default_tasks must be a non-empty tuple"),
    ({"image_size": (32,)}, r"image_size must be \(H, W\)"),
    ({"make": classmethod(Simulator.make)}, "does not implement make"),
])
def test_a_simulator_that_breaks_its_declarations_is_refused_naming_the_plugin(attrs, message):
    cls = _broken(**attrs)

    class BadSims:
        @staticmethod
        @wamkit.hookimpl
        def register_simulators(register):
            register(cls)

    with pytest.raises(PluginError, match=f"plugin 'BadSims': simulator 'Broken'.*{message}"):
        load_registry(extra=(BadSims,), entry_points=False)


def _run_checks(cls) -> dict[str, str]:
    """Contract check name -> 'ok' or the failure."""
    return contract_results(cls, load_registry(entry_points=False), skip=("check_unique_name",))


def test_the_contract_suite_catches_broken_simulators():
    from wamkit_testplugin.sim import PointReach, PointReachEnv

    assert set(_run_checks(PointReach).values()) == {"ok"}

    class Drifting(PointReachEnv):  # the start state does not follow from the seed
        calls = 0

        def reset(self, seed, episode=0):
            Drifting.calls += 1
            return super().reset(seed + Drifting.calls, episode)

    class Float64State(PointReachEnv):
        def _observation(self):
            obs = dict(super()._observation())
            obs["observation.state"] = obs["observation.state"].astype(np.float64)
            return obs

    class Endless(PointReachEnv):
        def step(self, action):
            obs, success, _ = super().step(action)
            return obs, success, False

    def sim(env_cls):
        return _broken(make=classmethod(lambda cls, task, *, image_size, cameras, max_steps, lazy=True:
                                        env_cls(task, image_size, max_steps, lazy)))

    assert "differ at step 0" in _run_checks(sim(Drifting))["check_simulator_deterministic"]
    assert "observation.state must be a finite float32" in _run_checks(sim(Float64State))["check_simulator_observations"]
    assert "not done after 3 steps" in _run_checks(sim(Endless))["check_simulator_step_budget"]
    class FixedSize(PointReachEnv):  # ignores the image size it is asked for
        def __init__(self, task, image_size, max_steps, lazy):
            super().__init__(task, (32, 32), max_steps, lazy)

    wrong_size = sim(FixedSize)
    wrong_size.image_size = (16, 16)
    assert "must be uint8 [16, 16, 3] (image_size (16, 16)), got uint8 [32, 32, 3]" in \
        _run_checks(wrong_size)["check_simulator_observations"]


def test_wamkit_eval_runs_a_plugin_simulator_from_a_plain_shell(tmp_path):
    out = tmp_path / "eval"
    r = subprocess.run([WAMKIT, "eval", "--env", "point-reach", "--checkpoint", "expert", "--episodes", "3",
                        "--workers", "1", "--out", str(out)], capture_output=True, text=True, env=PLAIN_ENV,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    rows = [json.loads(p.read_text()) for p in sorted((out / "episodes").rglob("*.json"))]
    assert sorted({x["task"] for x in rows}) == ["point-far", "point-near"] and len(rows) == 6
    assert all(x["success"] for x in rows)
    # the expert reads no image: only the recorded episode (the first of each task) renders, every frame
    assert [x["renders"] == (x["steps"] + 1 if x["episode"] == 0 else 0) for x in rows] == [True] * 6
    assert summary["throughput"]["episodes_run"] == 6
    assert list((out / "videos").glob("*.mp4"))


def test_wamkit_eval_names_the_simulators_and_refuses_what_one_cannot_do(tmp_path):
    r = subprocess.run([WAMKIT, "eval", "--help"], capture_output=True, text=True, timeout=120)
    assert "point-reach: A point agent reaching a goal" in " ".join(r.stdout.split())
    r = subprocess.run([WAMKIT, "eval", "--env", "nope", "--checkpoint", "expert"], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "invalid choice: 'nope'" in r.stderr and "point-reach" in r.stderr
    r = subprocess.run([WAMKIT, "eval", "--env", "point-reach", "--checkpoint", "expert", "--suite", "robustness",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "simulator 'point-reach' is not perturbable" in r.stderr
    r = subprocess.run([WAMKIT, "eval", "--env", "point-reach", "--checkpoint", "expert", "--tasks", "point-mid",
                        "--out", str(tmp_path / "y")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown point-reach task(s) 'point-mid' (allowed: point-near, point-far)" in r.stderr


def test_an_action_of_the_wrong_width_stops_the_evaluation_naming_the_episode(tmp_path):
    from wamkit_testplugin.sim import PointExpert, PointReach

    from wamkit.core.registry import using_registry
    from wamkit.runtime.eval.harness import EvalSpec, PolicySpec, evaluate
    from wamkit.runtime.eval.protocol import PolicyError

    class WideExpert(PointExpert):
        def act(self, observation):
            return np.zeros(3, np.float32)

    class Wide(PointReach):
        """Point-reach whose expert acts in 3-d."""

        name = "wide-reach"

        @classmethod
        def expert(cls, task):
            return WideExpert()

    class Plugin:
        @staticmethod
        @wamkit.hookimpl
        def register_simulators(register):
            register(Wide)

    with using_registry(load_registry(extra=(Plugin,), entry_points=False)):
        with pytest.raises(PolicyError, match=r"shape \[3\] at step 1 of point-near episode 0; this simulator takes \[2\]"):
            evaluate(PolicySpec("expert"), EvalSpec(env="wide-reach", tasks=("point-near",), episodes=1, max_steps=5),
                     tmp_path / "wide", log=lambda m: None)


def test_a_simulator_without_lockstep_runs_task_by_task_and_closes_other_envs_before_building(tmp_path):
    """For a simulator that does not run in lockstep (LIBERO: ~1 GB per scene, and a renderer torn down
    after another scene was built corrupts that scene's frames) the harness queues episodes task by task
    and closes every other idle env before it builds the next one: at most one env is alive."""
    from wamkit_testplugin.sim import PointReach, PointReachEnv

    from wamkit.core.registry import using_registry
    from wamkit.runtime.eval.harness import EvalSpec, PolicySpec, evaluate

    events = []

    class Tracked(PointReachEnv):
        alive = 0

        def __init__(self, task, *a):
            super().__init__(task, *a)
            Tracked.alive += 1
            events.append(("make", task, Tracked.alive))

        def close(self):
            Tracked.alive -= 1
            events.append(("close", self.instruction.split()[-2], Tracked.alive))
            super().close()

    class Solo(PointReach):
        """Point-reach without lockstep."""

        name = "solo-reach"
        lockstep = False

        @classmethod
        def make(cls, task, *, image_size, cameras, max_steps, lazy=True):
            return Tracked(task, image_size, max_steps, lazy)

    class Plugin:
        @staticmethod
        @wamkit.hookimpl
        def register_simulators(register):
            register(Solo)

    with using_registry(load_registry(extra=(Plugin,), entry_points=False)):
        evaluate(PolicySpec("expert"), EvalSpec(env="solo-reach", tasks=("point-near", "point-far"), episodes=3,
                                                max_steps=None, videos=0), tmp_path / "solo", log=lambda m: None)
        rows = [json.loads(p.read_text()) for p in sorted((tmp_path / "solo" / "episodes").rglob("*.json"))]
    assert [e[:2] for e in events if e[0] == "make"] == [("make", "point-near"), ("make", "point-far")]
    assert max(n for _, _, n in events) == 1  # never two envs at once
    assert len(rows) == 6 and all(r["steps"] <= Solo.max_steps for r in rows)  # max_steps None: the simulator's


def test_first_episode_runs_later_episode_indices_with_the_same_seeds(tmp_path):
    """``--first-episode 3 --episodes 2`` runs episodes 3 and 4 exactly as a run of 5 from 0 runs them
    (a simulator with fixed start states then starts from states 3 and 4: held-out init states)."""
    from wamkit.runtime.eval.harness import evaluate
    from wamkit.runtime.eval.spec import EvalSpec, PolicySpec
    from wamkit.runtime.eval.summary import load_episodes

    def run(out, **kw):
        spec = EvalSpec(env="point-reach", tasks=("point-far",), max_steps=None, videos=0, **kw)
        return evaluate(PolicySpec("expert"), spec, out, log=lambda m: None), load_episodes(out)

    summary, late = run(tmp_path / "late", episodes=2, first_episode=3)
    _, full = run(tmp_path / "full", episodes=5)
    assert sorted(r["episode"] for r in late) == [3, 4]
    assert summary["cells"]["clean"]["episodes"] == 2
    pick = {r["episode"]: (r["seed"], r["steps"], r["success"]) for r in full}
    assert {r["episode"]: (r["seed"], r["steps"], r["success"]) for r in late} == {3: pick[3], 4: pick[4]}
