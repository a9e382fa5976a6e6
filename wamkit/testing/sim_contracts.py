"""Contract checks of simulators (:class:`wamkit.core.simulators.Simulator`): observations in the
policy protocol's layout, episodes that are functions of their seed, the step budget, the expert.

A simulator that cannot run on this machine (its ``check()`` raises) is skipped, with its reason.
"""

from __future__ import annotations

from typing import Any

import weakref

import numpy as np

from wamkit.testing.failures import fail

IMAGE_PREFIX = "observation.images."
_STEPS = 3


def _available(cls) -> None:
    try:
        cls.check()
    except ValueError as exc:
        import pytest

        pytest.skip(f"simulator {cls.name!r} cannot run here: {exc}")


class _Shared:
    """One env per simulator for all its checks (a LIBERO scene takes seconds to build); not closed
    by a check, closed when the contract env goes."""

    def __init__(self, sim) -> None:
        self.sim = sim

    def __enter__(self):
        return self.sim

    def __exit__(self, *exc) -> None:
        pass


def _close_quietly(sim) -> None:
    try:
        sim.close()
    except Exception:  # noqa: BLE001 - at interpreter exit the renderer may already be gone
        pass


def _env(cls, env) -> _Shared:
    """The simulator's shared env for these checks (``max_steps`` = :data:`_STEPS`)."""
    _available(cls)
    key = ("simulator-env", cls)
    if key not in env.results:
        sim = cls.make(cls.default_tasks[0], image_size=cls.image_size, cameras=(), max_steps=_STEPS, lazy=True)
        env.results[key] = sim
        weakref.finalize(env, _close_quietly, sim)
    return _Shared(env.results[key])


def _actions(cls, n: int) -> list[np.ndarray]:
    """``n`` fixed actions in ``[-1, 1]`` (scaled into the first action's range by the env)."""
    rng = np.random.default_rng(0)
    return [rng.uniform(-1, 1, cls.action_dim).astype(np.float32) for _ in range(n)]


def _check_observation(cls, obs: Any, where: str) -> None:
    if not isinstance(obs, dict):
        fail(cls, f"{where} returned {type(obs).__name__}, expected an observation dict")
    if not isinstance(obs.get("task"), str) or not obs["task"]:
        fail(cls, f"{where}: observation['task'] must be the instruction (a non-empty str), got {obs.get('task')!r}")
    state = obs.get("observation.state")
    if not (isinstance(state, np.ndarray) and state.dtype == np.float32 and state.ndim == 1
            and np.isfinite(state).all()):
        fail(cls, f"{where}: observation.state must be a finite float32 [S] array, got "
                  f"{getattr(state, 'dtype', type(state).__name__)} {list(getattr(state, 'shape', []))}")
    images = [k for k in obs if k.startswith(IMAGE_PREFIX)]
    if not images:
        fail(cls, f"{where}: no {IMAGE_PREFIX}<camera> key (keys: {sorted(obs)})")
    want = (*cls.image_size, 3)
    for k in images:
        img = obs[k]
        if not (isinstance(img, np.ndarray) and img.dtype == np.uint8 and img.shape == want):
            fail(cls, f"{where}: {k} must be uint8 {list(want)} (image_size {cls.image_size}), got "
                      f"{getattr(img, 'dtype', type(img).__name__)} {list(getattr(img, 'shape', []))}")


def _digest(obs: dict) -> dict[str, bytes]:
    return {k: np.asarray(v).tobytes() if not isinstance(v, str) else v.encode() for k, v in sorted(obs.items())}


def check_simulator_observations(cls, env):
    """reset and step give observations in the protocol's layout (images at ``image_size``), and
    ``step`` returns ``(observation, success: bool, done: bool)``."""
    with _env(cls, env) as sim:
        _check_observation(cls, sim.reset(3, 0), "reset(3, 0)")
        if not isinstance(sim.instruction, str) or not sim.instruction:
            fail(cls, f"env.instruction must be the task text, got {sim.instruction!r}")
        for a in _actions(cls, _STEPS):
            out = sim.step(a)
            if not (isinstance(out, tuple) and len(out) == 3):
                fail(cls, f"step() must return (observation, success, done), got {type(out).__name__}")
            obs, success, done = out
            if not (isinstance(success, bool) and isinstance(done, bool)):
                fail(cls, f"step(): success and done must be bool, got {type(success).__name__}, "
                          f"{type(done).__name__}")
            _check_observation(cls, obs, "step()")
            if done:
                break


def check_simulator_deterministic(cls, env):
    """An episode is a function of its seed: two resets with one seed, then the same actions, give
    the same observations, byte for byte (the harness reuses envs and compares results on resume)."""
    with _env(cls, env) as sim:
        runs = []
        for _ in range(2):
            trace = [_digest(dict(sim.reset(11, 1)))]
            for a in _actions(cls, _STEPS):
                trace.append(_digest(dict(sim.step(a)[0])))
            runs.append(trace)
        for t, (a, b) in enumerate(zip(*runs)):
            bad = [k for k in a if a[k] != b.get(k)]
            if bad or set(a) != set(b):
                fail(cls, f"two episodes with seed 11 differ at step {t} in {bad or sorted(set(a) ^ set(b))}")


def check_simulator_step_budget(cls, env):
    """``make(..., max_steps=n)``: an episode is done after at most ``n`` steps."""
    with _env(cls, env) as sim:
        sim.reset(0, 0)
        done = False
        for t, a in enumerate(_actions(cls, _STEPS)):
            _, success, done = sim.step(a)
            if done or success:
                break
        if not (done or success):
            fail(cls, f"max_steps={_STEPS}: the episode is not done after {_STEPS} steps")


def check_simulator_expert(cls, env):
    """A scripted expert, where there is one, follows the policy protocol and acts in ``action_dim``."""
    _available(cls)
    try:
        try:
            expert = cls.expert(cls.default_tasks[0])
        except ValueError:
            return  # no scripted expert: allowed
        _check_expert(cls, env, expert)
    finally:  # the last check of a simulator: its shared env goes now, before the renderer's exit hooks
        sim = env.results.pop(("simulator-env", cls), None)
        if sim is not None:
            _close_quietly(sim)


def _check_expert(cls, env, expert) -> None:
    for attr in ("name", "cameras", "image_size", "replan_ms"):
        if not hasattr(expert, attr):
            fail(cls, f"expert() gives {type(expert).__name__} without `{attr}` (the policy protocol)")
    with _env(cls, env) as sim:
        obs = sim.reset(0, 0)
        expert.reset()
        a = np.asarray(expert.act(obs))
        if a.dtype != np.float32 or a.shape != (cls.action_dim,):
            fail(cls, f"expert().act() gave {a.dtype} {list(a.shape)}, expected float32 [{cls.action_dim}]")


SIMULATOR_CHECKS = [check_simulator_observations, check_simulator_deterministic, check_simulator_step_budget,
                    check_simulator_expert]
