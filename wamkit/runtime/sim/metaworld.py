"""Meta-World v3 in wamkit: one task's env, scripted expert and offscreen cameras, shared by the demo
dataset builder (:mod:`wamkit.runtime.data.demo`) and closed-loop evaluation
(:mod:`wamkit.runtime.eval.envs`), so that evaluation sees exactly what was recorded: the same
cameras, resolution, renderer settings, orientation and instruction text.

Corner cameras (``corner``, ``corner2``–``corner4``) have their up axis pointing down, so they
render rotated by 180°: :func:`orient` rotates them back (rows *and* columns flipped; flipping
only rows would mirror the scene), as LeRobot's Meta-World env does for ``corner2``.
"""

from __future__ import annotations

import contextlib
import copy
import functools
import os
import warnings
from typing import Any, Callable, Iterator, Sequence

import numpy as np

# Offscreen rendering: MuJoCo picks its GL backend when it is first imported, so this must be
# set before anything imports mujoco (set MUJOCO_GL yourself to use osmesa or glfw).
os.environ.setdefault("MUJOCO_GL", "egl")

DEPTH_MAX_M = 3.0
DEFAULT_CAMERAS = ("corner", "gripperPOV")

CAMERA_KEYS = {"gripperPOV": "gripper"}
"""MuJoCo camera name → feature key suffix (``observation.images.<key>``)."""
ROTATED_CAMERAS = frozenset({"corner", "corner2", "corner3", "corner4"})
"""Cameras whose renders are rotated by 180° (up axis pointing down)."""

TASK_TEXT = {
    "reach-v3": "reach the goal position",
    "push-v3": "push the puck to the goal",
    "pick-place-v3": "pick up the puck and place it at the goal",
    "button-press-topdown-v3": "press the button from the top",
    "button-press-v3": "press the button",
    "drawer-open-v3": "open the drawer",
    "drawer-close-v3": "close the drawer",
    "door-open-v3": "open the door",
    "window-open-v3": "open the window",
    "window-close-v3": "close the window",
    "peg-insert-side-v3": "insert the peg into the hole from the side",
}
"""Natural-language instruction per task; other tasks get their name in words."""

def task_text(task: str) -> str:
    return TASK_TEXT.get(task) or task.removesuffix("-v3").replace("-", " ")


def camera_key(camera: str) -> str:
    return CAMERA_KEYS.get(camera, camera)


def orient(camera: str, image: np.ndarray) -> np.ndarray:
    """A render of ``camera`` the right way up (corner cameras are rotated by 180°)."""
    return np.ascontiguousarray(image[::-1, ::-1]) if camera in ROTATED_CAMERAS else image


_VARIATIONS: dict[tuple[str, int], list] = {}
_COMPILED: dict[str, Any] = {}  # scene XML path -> its model as compiled (never stepped, never edited)
_RENDERERS: dict[tuple, list] = {}  # (pid, task, height, width, depth) -> [renderer, TaskSims using it]


@functools.cache
def _compiled_once(env_cls: type) -> type:
    """``env_cls`` with its MuJoCo model compiled from the XML once per process and copied for every
    further env (``mj_copyModel``: the same model, ~15x faster than parsing and compiling it again,
    which was ~0.2 s of each evaluation env)."""
    import mujoco

    def _initialize_simulation(self):
        if self.fullpath not in _COMPILED:
            _COMPILED[self.fullpath] = mujoco.MjModel.from_xml_path(self.fullpath)
        model = copy.deepcopy(_COMPILED[self.fullpath])
        # as gymnasium's MujocoEnv does: grow the offscreen buffer to the env's size, never shrink it
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    return type(env_cls.__name__, (env_cls,), {"_initialize_simulation": _initialize_simulation,
                                                "__module__": env_cls.__module__})


def _shared_renderer(key: tuple, model: Any, owner: Any) -> Any:
    """One offscreen renderer (GL context and MuJoCo render context: the scene's meshes and textures
    uploaded, ~0.4 s on software GL) for every :class:`TaskSim` of a task and size in this process.
    Sound because the envs of a task are built from one XML and wamkit's scene edits touch only what
    :func:`update_scene` reads from each env's own model (cameras, lights, material colours), never
    meshes or textures."""
    import mujoco

    if key not in _RENDERERS:
        renderer = mujoco.Renderer(model, key[2], key[3])
        if key[4]:
            renderer.enable_depth_rendering()
        _RENDERERS[key] = [renderer, set()]
    _RENDERERS[key][1].add(id(owner))
    return _RENDERERS[key][0]


def _release_renderer(key: tuple, owner: Any) -> None:
    entry = _RENDERERS.get(key)
    if entry is None:
        return
    entry[1].discard(id(owner))
    if not entry[1]:
        del _RENDERERS[key]
        with contextlib.suppress(Exception):
            entry[0].close()


def update_scene(renderer: Any, model: Any, data: Any, camera: str) -> None:
    """``renderer.update_scene(data, camera)`` from ``model`` (the env's own, which a shared renderer
    was not built from): MuJoCo's default scene options, a fixed camera by name."""
    import mujoco

    cam = mujoco.MjvCamera()
    cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam.fixedcamid < 0:
        raise ValueError(f'The camera "{camera}" does not exist.')
    cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
    mujoco.mjv_updateScene(model, data, _scene_option(), None, cam, mujoco.mjtCatBit.mjCAT_ALL, renderer.scene)


@functools.cache
def _scene_option() -> Any:
    import mujoco

    return mujoco.MjvOption()


def make_mt1(task: str, seed: int):
    """``gym.make("Meta-World/MT1", env_name=task, seed=seed)``, with MT1's 50 goal variations sampled
    once per process and task (sampling builds a scene and resets it 50 times, ~1 s of the ~2 s an
    env takes to make): the same wrappers and tasks as Meta-World's own ``make_mt_envs``."""
    import gymnasium as gym
    import metaworld

    init = getattr(metaworld, "_init_each_env", None)
    if init is None:  # another Meta-World than the lock's: its own path
        return gym.make("Meta-World/MT1", env_name=task, seed=seed, disable_env_checker=True)
    key = (task, seed)
    if key not in _VARIATIONS:
        _VARIATIONS[key] = goal_variations(task, seed)
    env = init(env_cls=_compiled_once(metaworld.ALL_V3_ENVIRONMENTS[task]), tasks=_VARIATIONS[key], seed=seed,
               num_tasks=1)
    return gym.wrappers.OrderEnforcing(env)


def goal_variations(task: str, seed: int) -> list:
    """``metaworld.MT1(task, seed).train_tasks``: MT1's 50 goal variations, sampled once per machine and
    Meta-World version and kept as JSON under the wamkit cache (``metaworld/``). Sampling builds a
    scene and resets it 50 times (~1 s of every process's first env of a task: each eval worker
    paid it per task); the tasks are rebuilt from the stored goal vectors exactly as MT1 encodes them
    (same values, dtype and order; no pickle is read back from disk)."""
    import json
    import pickle
    from importlib.metadata import version

    import metaworld
    from metaworld.env_dict import ML1_ARGS_KWARGS

    from wamkit.core.cache import cache_root
    from wamkit.core.io import write_text_atomic

    path = cache_root() / "metaworld" / f"{task}-seed{seed}-metaworld{version('metaworld')}.json"
    try:
        rec = json.loads(path.read_text())
        vecs = [np.asarray(v, dtype=rec["dtype"]).reshape(rec["shape"]) for v in rec["rand_vecs"]]
        encode, override = metaworld._encode_task, metaworld._MT_OVERRIDE  # how MT1 builds its tasks
    except (OSError, ValueError, KeyError, TypeError, AttributeError):  # absent, unreadable, another Meta-World
        tasks = list(metaworld.MT1(task, seed=seed).train_tasks)
        vecs = [pickle.loads(t.data)["rand_vec"] for t in tasks]  # MT1's own bytes, made just now
        with contextlib.suppress(OSError):  # a read-only cache only costs the next process the sampling
            path.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(path, json.dumps({"task": task, "seed": seed, "dtype": str(vecs[0].dtype),
                                                "shape": list(vecs[0].shape),
                                                "rand_vecs": [v.ravel().tolist() for v in vecs]}))
        return tasks
    kwargs = {k: v for k, v in ML1_ARGS_KWARGS[task]["kwargs"].items() if k != "task_id"}
    cls = metaworld.ALL_V3_ENVIRONMENTS[task]
    return [encode(task, {**kwargs, "rand_vec": v, "env_cls": cls, **override}) for v in vecs]


class TaskSim:
    """One Meta-World task: env, expert and offscreen renderers (closed by :meth:`close`)."""

    def __init__(self, task: str, seed: int, image_size: Sequence[int], cameras: Sequence[str], depth: bool):
        import mujoco
        from metaworld.policies import ENV_POLICY_MAP

        if task not in ENV_POLICY_MAP:
            raise ValueError(f"demo dataset: no scripted expert for task {task!r} "
                             f"(allowed: {', '.join(sorted(ENV_POLICY_MAP))})")
        self.task, self.cameras, self.depth = task, tuple(cameras), depth
        self.env = make_mt1(task, seed)
        self.renderers: list[Any] = []
        try:
            self.env.get_wrapper_attr("toggle_sample_tasks_on_reset")(False)
            self.variations = list(self.env.get_wrapper_attr("tasks"))
            self.policy = ENV_POLICY_MAP[task]()
            u = self.env.unwrapped
            self.model, self.data = u.model, u.data
            # Software GL: no multisampling, shadows or reflections (~10x faster, see environment.md).
            self.model.vis.quality.offsamples = 0
            self.model.light_castshadow[:] = 0
            self.model.mat_reflectance[:] = 0
            h, w = (int(x) for x in image_size)
            self.renderers.append((os.getpid(), task, h, w, False))  # a forked child builds its own
            self.rgb = _shared_renderer(self.renderers[-1], self.model, self)
            self.dep = None
            if depth:
                self.renderers.append((os.getpid(), task, h, w, True))
                self.dep = _shared_renderer(self.renderers[-1], self.model, self)
        except BaseException:
            self.close()
            raise

    def render_camera(self, cam: str) -> np.ndarray:
        """One camera's RGB image uint8 ``[H, W, 3]`` of the current state, the right way up."""
        update_scene(self.rgb, self.model, self.data, cam)
        return orient(cam, self.rgb.render()).copy()

    def render(self) -> dict[str, np.ndarray]:
        out = {}
        for cam in self.cameras:
            key = camera_key(cam)
            out[f"observation.images.{key}"] = self.render_camera(cam)
            if self.dep is not None:
                update_scene(self.dep, self.model, self.data, cam)
                d = orient(cam, self.dep.render()).astype(np.float32)
                out[f"observation.depth.{key}"] = np.minimum(d, DEPTH_MAX_M)[..., None]
        return out

    def reset(self, ep_seed: int, before_reset: Callable[[], None] | None = None) -> np.ndarray:
        """Pick the goal variation and reset, both from ``ep_seed``; returns the first observation.

        ``before_reset`` runs between choosing the variation and the env's reset (evaluation
        edits the scene there)."""
        rng = np.random.default_rng(ep_seed)
        self.env.unwrapped.set_task(self.variations[int(rng.integers(len(self.variations)))])
        if before_reset is not None:
            before_reset()
        obs, _ = self.env.reset(seed=ep_seed)
        # Meta-World moves the goal site in the model after its last mj_forward, so the first render
        # would show the previous episode's goal (a frame that depended on which episode came
        # before); recompute the derived positions (the state and the physics are unchanged).
        import mujoco

        mujoco.mj_forward(self.model, self.data)
        return obs

    def rollout(self, ep_seed: int, max_steps: int, post_success_steps: int) -> list[dict[str, Any]] | None:
        """Frames of one expert episode, ending ``post_success_steps`` after the first success, or
        ``None`` when it did not succeed within ``max_steps``."""
        obs = self.reset(ep_seed)
        frames: list[dict[str, Any]] = []
        success_at = None
        text = task_text(self.task)
        for t in range(max_steps):
            frame = self.render()
            action = np.clip(np.asarray(self.policy.get_action(obs), dtype=np.float32), -1.0, 1.0)
            frame["observation.state"] = np.asarray(obs[:4], dtype=np.float32)
            frame["action"] = action
            obs, reward, terminated, truncated, info = self.env.step(action)
            ok = bool(info.get("success", 0.0))
            frame["next.reward"] = np.array([reward], dtype=np.float32)
            frame["next.success"] = np.array([ok])
            frame["task"] = text
            frames.append(frame)
            if ok and success_at is None:
                success_at = t
            if success_at is not None and t >= success_at + post_success_steps:
                return frames
            if truncated or terminated:
                break
        return None

    def close(self) -> None:
        for key in self.renderers:
            _release_renderer(key, self)
        self.renderers = []
        with contextlib.suppress(Exception):
            self.env.close()


@contextlib.contextmanager
def quiet() -> Iterator[None]:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=UserWarning, module=r"(gymnasium|metaworld)\.")
        warnings.filterwarnings("ignore", message=r".*Constant\(s\) may be too high.*")
        yield
