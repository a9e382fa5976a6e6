"""Eval-time perturbations of Meta-World in the spirit of LIBERO-Plus's seven axes.

Each :class:`Perturbation` is an ``axis`` and a ``level`` (0 = none, 1–3 = increasingly far
from the training distribution). Its concrete values for an episode are drawn from
``SeedSequence([episode seed, axis index, level])``, so an (episode seed, axis, level)
triple always gives the same scene — by test — and the nominal scene is restored before
every reset.

=============  ==========================================================================
axis           what changes (per level l)
=============  ==========================================================================
``camera``     every rendered camera moves by 4·l cm (gripper camera 1·l cm) in a random
               direction and tilts by 4·l° about a random axis
``robot_init`` the hand starts 4·l cm away from its nominal start (random xy direction)
``language``   the instruction is replaced by the level-l paraphrase (:data:`PARAPHRASES`)
``lighting``   the lights dim to 1 − 0.25·l of their strength, tinted and redirected
``background`` floor, table and wall materials are tinted towards a random colour, 0.3·l
``noise``      Gaussian pixel noise of σ = 8·l (of 255) on every camera image
``layout``     objects and goals shift by 3·l cm in a random xy direction (the goal
               variation's ``rand_vec``)
=============  ==========================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

AXES = ("camera", "robot_init", "language", "lighting", "background", "noise", "layout")
LEVELS = (1, 2, 3)

PARAPHRASES: dict[str, tuple[str, str, str]] = {
    "reach-v3": ("move the gripper to the goal position",
                 "bring the robot hand over to the target location",
                 "without touching anything, get your hand to where the goal marker is"),
    "push-v3": ("push the puck onto the goal",
                "slide the round puck along the table until it reaches the target",
                "the puck should end up at the goal: shove it there"),
    "button-press-topdown-v3": ("press the button down from above",
                                "push the button by moving down onto it from the top",
                                "go above the button and press it all the way down"),
    "drawer-open-v3": ("pull the drawer open",
                       "grab the drawer handle and slide it out",
                       "the drawer is closed; open it by pulling its handle"),
    "door-open-v3": ("open the door",
                     "swing the door open by its handle",
                     "the door is shut; pull it open using the handle"),
}
"""Three paraphrases per demo task, from close to the training prompt to far from it."""

MATERIALS = ("basic_floor", "table_wood", "wall_metal")


@dataclass(frozen=True)
class Perturbation:
    """One robustness cell: an axis of :data:`AXES` at a level (0 = the clean scene)."""

    axis: str = "none"
    level: int = 0

    def __post_init__(self) -> None:
        if self.level == 0 or self.axis == "none":
            object.__setattr__(self, "axis", "none")
            object.__setattr__(self, "level", 0)
            return
        if self.axis not in AXES:
            raise ValueError(f"perturbation axis {self.axis!r} is not one of: none, {', '.join(AXES)}")
        if self.level not in LEVELS:
            raise ValueError(f"perturbation level {self.level} is not one of {LEVELS}")

    @property
    def label(self) -> str:
        return "clean" if self.axis == "none" else f"{self.axis}-{self.level}"

    @classmethod
    def parse(cls, text: str) -> "Perturbation":
        """``clean`` or ``<axis>-<level>``."""
        if text in ("clean", "none"):
            return cls()
        axis, _, level = text.rpartition("-")
        if not axis or not level.isdigit():
            raise ValueError(f"perturbation {text!r}: expected 'clean' or '<axis>-<level>' "
                             f"(axes: {', '.join(AXES)}; levels: {LEVELS})")
        return cls(axis, int(level))

    def rng(self, episode_seed: int) -> np.random.Generator:
        index = AXES.index(self.axis) + 1 if self.axis in AXES else 0
        return np.random.default_rng(np.random.SeedSequence([int(episode_seed), index, self.level]))


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=n)
    return v / max(np.linalg.norm(v), 1e-9)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def model_nominal(m: Any) -> dict[str, np.ndarray]:
    """The MjModel values :func:`edit_model` changes: cameras, lights, headlight, material colours."""
    return {"cam_pos": m.cam_pos.copy(), "cam_quat": m.cam_quat.copy(),
            "light_diffuse": m.light_diffuse.copy(), "light_dir": m.light_dir.copy(),
            "head_diffuse": m.vis.headlight.diffuse.copy(), "head_ambient": m.vis.headlight.ambient.copy(),
            "mat_rgba": m.mat_rgba.copy()}


def restore_model(m: Any, n: dict[str, np.ndarray]) -> None:
    """Put back the values :func:`model_nominal` took."""
    m.cam_pos[:], m.cam_quat[:] = n["cam_pos"], n["cam_quat"]
    m.light_diffuse[:], m.light_dir[:] = n["light_diffuse"], n["light_dir"]
    m.vis.headlight.diffuse[:], m.vis.headlight.ambient[:] = n["head_diffuse"], n["head_ambient"]
    m.mat_rgba[:] = n["mat_rgba"]


def edit_model(m: Any, n: dict[str, np.ndarray], p: Perturbation, rng: np.random.Generator,
               cameras: Sequence[tuple[int, float]], mat_ids: Sequence[int]) -> None:
    """The camera, lighting and background axes as edits of MjModel ``m`` from its nominal values
    ``n`` (other axes: nothing). ``cameras``: ``(camera id, metres of shift a level)``; ``mat_ids``:
    the materials the background axis recolours. Shared by every MuJoCo simulator, so one level
    means the same edit (and the same draws) on Meta-World and LIBERO."""
    lv = p.level
    if p.axis == "camera":
        for cid, metres in cameras:
            m.cam_pos[cid] = n["cam_pos"][cid] + metres * lv * _unit(rng, 3)
            half = np.deg2rad(4.0 * lv) / 2
            q = np.concatenate([[np.cos(half)], np.sin(half) * _unit(rng, 3)])
            m.cam_quat[cid] = _quat_mul(n["cam_quat"][cid], q)
    elif p.axis == "lighting":
        tint = 1.0 - 0.15 * lv * rng.uniform(0, 1, size=3)
        scale = 1.0 - 0.25 * lv
        m.light_diffuse[:] = n["light_diffuse"] * scale * tint
        m.vis.headlight.diffuse[:] = n["head_diffuse"] * scale * tint
        m.vis.headlight.ambient[:] = n["head_ambient"] * scale
        for i in range(m.nlight):
            d = n["light_dir"][i] + 0.3 * lv * _unit(rng, 3)
            m.light_dir[i] = d / max(np.linalg.norm(d), 1e-9)
    elif p.axis == "background":
        for i in mat_ids:
            colour = rng.uniform(0.2, 1.0, size=3)
            a = 0.3 * lv
            m.mat_rgba[i, :3] = (1 - a) * n["mat_rgba"][i, :3] + a * colour


class SceneEditor:
    """Applies a :class:`Perturbation` to a Meta-World env and undoes it (nominal values kept)."""

    def __init__(self, env: Any, cameras: tuple[str, ...]) -> None:
        import mujoco

        self.u = env.unwrapped
        m = self.u.model
        self.cam_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in cameras]
        self.cameras = cameras
        self.mat_ids = [i for i in (mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_MATERIAL, n) for n in MATERIALS) if i >= 0]
        self.nominal = {**model_nominal(m), "hand_init_pos": np.array(self.u.hand_init_pos, dtype=np.float64)}

    def restore(self) -> None:
        restore_model(self.u.model, self.nominal)
        self.u.hand_init_pos = self.nominal["hand_init_pos"].copy()

    def before_reset(self, p: Perturbation, rng: np.random.Generator) -> None:
        """Model edits that must be in place when the env resets (after ``set_task``)."""
        self.restore()
        lv = p.level
        cams = [(cid, 0.01 if cam == "gripperPOV" else 0.04) for cam, cid in zip(self.cameras, self.cam_ids)]
        edit_model(self.u.model, self.nominal, p, rng, cams, self.mat_ids)
        if p.axis == "robot_init":
            d = np.concatenate([_unit(rng, 2), [0.0]])
            self.u.hand_init_pos = self.nominal["hand_init_pos"] + 0.04 * lv * d
        elif p.axis == "layout":
            vec = np.array(self.u._last_rand_vec, dtype=np.float64)
            d = _unit(rng, 2) * 0.03 * lv
            for start in range(0, len(vec) - 1, 3):  # (x, y, z) triples: objects then goals
                vec[start:start + 2] += d
            self.u._last_rand_vec = vec

    @staticmethod
    def instruction(p: Perturbation, task: str, default: str) -> str:
        if p.axis != "language":
            return default
        if task not in PARAPHRASES:
            raise ValueError(f"no paraphrases for task {task!r} (have: {', '.join(PARAPHRASES)})")
        return PARAPHRASES[task][p.level - 1]

    @staticmethod
    def noise(p: Perturbation, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray | None:
        """This observation's pixel noise for one camera image of ``shape`` (float64), drawn from
        ``rng`` whether or not the image is ever rendered (so later draws do not depend on what
        was read), or None when ``p`` adds none."""
        if p.axis != "noise":
            return None
        return rng.normal(0.0, 8.0 * p.level, size=shape)

    @staticmethod
    def apply_noise(image: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
        if noise is None:
            return image
        return np.clip(np.rint(image.astype(np.float32) + noise), 0, 255).astype(np.uint8)

    @classmethod
    def image(cls, p: Perturbation, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``image`` with ``p``'s pixel noise drawn now (:meth:`noise`, :meth:`apply_noise`)."""
        return cls.apply_noise(image, cls.noise(p, image.shape, rng))
