"""``--env.type=wamkit_metaworld``: the lerobot env config of wamkit's Meta-World robustness suite."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

ENV_TYPE = "wamkit_metaworld"
DEMO_TASKS = ("reach-v3", "push-v3", "button-press-topdown-v3", "drawer-open-v3", "door-open-v3")
"""The 5 tasks of wamkit's demo dataset (``wamkit.runtime.eval.spec.DEFAULT_TASKS``); ``--env.task=demo``."""
METAWORLD_CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
"""The cameras of Meta-World v3's scenes (MuJoCo names)."""
CAMERA_ALIASES = {"gripper": "gripperPOV"}
"""Dataset camera keys that differ from the MuJoCo name (``observation.images.gripper`` is ``gripperPOV``)."""


class WamkitEnvConfigError(ValueError):
    """A bad ``--env.*`` value; the message names the field and what it allows."""


def _tasks(text: str) -> tuple[str, ...]:
    names = [t.strip() for t in str(text).split(",") if t.strip()]
    out: list[str] = []
    for n in names:
        for t in (DEMO_TASKS if n == "demo" else (n,)):
            if t not in out:
                out.append(t)
    if not out:
        raise WamkitEnvConfigError("env.task: empty (allowed: a Meta-World v3 task such as push-v3, a comma-separated "
                                   f"list of them, or 'demo' = {','.join(DEMO_TASKS)})")
    try:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    except ImportError as e:
        raise WamkitEnvConfigError(f"env.task: Meta-World is not installed ({e}); pip install 'wamkit[sim]'") from None
    bad = [t for t in out if t not in ALL_V3_ENVIRONMENTS]
    if bad:
        raise WamkitEnvConfigError(
            f"env.task: unknown Meta-World task(s) {', '.join(map(repr, bad))} (allowed: 'demo' = the 5 demo tasks "
            f"{', '.join(DEMO_TASKS)}, or any of the {len(ALL_V3_ENVIRONMENTS)} Meta-World v3 tasks: "
            f"{', '.join(ALL_V3_ENVIRONMENTS)}; several comma-separated)")
    return tuple(out)


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class WamkitMetaWorldEnv(EnvConfig):
    """wamkit's Meta-World robustness suite, rendered like the demo dataset, seeded like ``wamkit eval``.

    One cell per run: ``axis`` (``none`` = the clean scene, or one of wamkit's 7 perturbation axes)
    at ``level`` 1-3. Episode ``k`` of a task is episode ``k`` of ``wamkit eval --seed
    <wamkit_seed>``, where ``k`` is lerobot's reset seed, ``--seed`` + lerobot's episode index
    (:mod:`lerobot_env_wamkit.env`)."""

    task: str = "push-v3"
    """A Meta-World v3 task, several comma-separated, or ``demo`` (the 5 demo tasks); one vector env each."""
    axis: str = "none"
    """``none`` (or ``clean``), camera, robot_init, language, lighting, background, noise, layout."""
    level: int = 0
    """1-3 for a perturbation axis; 0 for ``none``."""
    episode_length: int = 200
    """Step limit per episode (``wamkit eval --max-steps``); episodes also end at the success flag."""
    wamkit_seed: int = 0
    """wamkit's evaluation seed (``wamkit eval --seed``) the episode seeds derive from."""
    cameras: str = "corner,gripper"
    """Rendered cameras, comma-separated: dataset keys or MuJoCo names (``gripper`` = ``gripperPOV``);
    each is ``pixels/<key>`` in the env and ``observation.images.<key>`` for the policy."""
    observation_height: int = 64
    observation_width: int = 64
    episodes_dir: str | None = None
    """If set, one JSON per finished episode under ``<episodes_dir>/<cell>/<task>/<k>.json``
    (``wamkit eval``'s ``episodes/`` layout and fields)."""
    seed_policy_noise: bool = True
    """With one sub-env (``--eval.batch_size`` resolving to 1: ``1``, or lerobot's ``0`` = auto on a
    machine of 1–2 cores or with one episode), seed torch's and numpy's global generators with each
    episode's seed before its reset, as ``wamkit eval`` does: a wamkit policy then gives ``wamkit eval
    --batch 1``'s actions (:mod:`lerobot_env_wamkit.env`, noise rule). No effect with several sub-envs
    or ``max_parallel_tasks`` > 1 (tasks in threads share the global generators)."""
    fps: int = 20
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from wamkit.interop import PARAPHRASES, PERTURBATION_AXES as AXES, PERTURBATION_LEVELS as LEVELS

        self.tasks = _tasks(self.task)
        axis = "none" if self.axis in ("none", "clean") else self.axis
        if axis != "none" and axis not in AXES:
            raise WamkitEnvConfigError(f"env.axis: {self.axis!r} is not a perturbation axis "
                                       f"(allowed: none, {', '.join(AXES)})")
        if axis == "none" and self.level != 0:
            raise WamkitEnvConfigError(f"env.level: {self.level} with env.axis=none (allowed: 0, the clean scene; "
                                       f"set env.axis to one of {', '.join(AXES)} for levels "
                                       f"{', '.join(map(str, LEVELS))})")
        if axis != "none" and self.level not in LEVELS:
            raise WamkitEnvConfigError(f"env.level: {self.level} is not a level of axis {axis!r} "
                                       f"(allowed: {', '.join(map(str, LEVELS))})")
        if axis == "language":
            missing = [t for t in self.tasks if t not in PARAPHRASES]
            if missing:
                raise WamkitEnvConfigError(f"env.task: {', '.join(missing)} has no paraphrases for env.axis=language "
                                           f"(allowed: {', '.join(PARAPHRASES)})")
        self.axis = axis
        for name in ("episode_length", "observation_height", "observation_width"):
            if int(getattr(self, name)) < 1:
                raise WamkitEnvConfigError(f"env.{name}: {getattr(self, name)} (allowed: an integer >= 1)")
        if self.wamkit_seed < 0:
            raise WamkitEnvConfigError(f"env.wamkit_seed: {self.wamkit_seed} (allowed: an integer >= 0)")
        keys = [c.strip() for c in str(self.cameras).split(",") if c.strip()]
        known = sorted({*METAWORLD_CAMERAS, *CAMERA_ALIASES})
        bad = [c for c in keys if c not in known]
        if bad or not keys or len(set(keys)) != len(keys):
            why = f"unknown {', '.join(map(repr, bad))}" if bad else ("empty" if not keys else "a camera twice")
            raise WamkitEnvConfigError(f"env.cameras: {why} (allowed: comma-separated, from {', '.join(known)})")
        from wamkit.interop import camera_key

        self.sim_cameras = tuple(CAMERA_ALIASES.get(c, c) for c in keys)
        if len(set(self.sim_cameras)) != len(keys):
            raise WamkitEnvConfigError(f"env.cameras: {self.cameras!r} names a camera twice "
                                       f"(gripper is gripperPOV)")
        h, w = int(self.observation_height), int(self.observation_width)
        self.features = {ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(4,)),
                         "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(4,))}
        self.features_map = {ACTION: ACTION, "agent_pos": OBS_STATE}
        for cam in self.sim_cameras:
            key = camera_key(cam)
            self.features[f"pixels/{key}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(h, w, 3))
            self.features_map[f"pixels/{key}"] = f"{OBS_IMAGES}.{key}"

    @property
    def cell(self) -> str:
        """wamkit's cell label: ``clean`` or ``<axis>-<level>``."""
        return "clean" if self.axis == "none" else f"{self.axis}-{self.level}"

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`lerobot_env_wamkit.env.WamkitSuiteEnv` (after the task)."""
        return {"axis": self.axis, "level": int(self.level), "wamkit_seed": int(self.wamkit_seed),
                "episode_length": int(self.episode_length), "cameras": self.sim_cameras,
                "image_size": (int(self.observation_height), int(self.observation_width)),
                "episodes_dir": self.episodes_dir, "seed_noise": bool(self.seed_policy_noise)}

    def create_envs(self, n_envs: int, use_async_envs: bool = False):
        from lerobot_env_wamkit.env import make_vector_envs

        if not isinstance(n_envs, int) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive int; got {n_envs!r}")
        kwargs = self.gym_kwargs
        if self.max_parallel_tasks > 1:  # tasks in threads share one global generator
            kwargs = {**kwargs, "seed_noise": False}
        return make_vector_envs(self.tasks, n_envs, use_async_envs, kwargs)
