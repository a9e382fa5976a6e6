"""The robustness suite's seven axes on LIBERO scenes (``wamkit eval --env libero --suite robustness``).

The same axes and levels as on Meta-World (:mod:`wamkit.runtime.eval.perturb`), so the results page
reads the same for both benchmarks; each draw comes from the cell's generator seeded by the episode
(:meth:`Perturbation.rng`), so an episode is the same in every run and every worker. Per level ``lv``:

=============  ===========================================================================
camera         the agent-view camera moved 4·lv cm and turned 4·lv° about a random axis,
               the wrist camera 1·lv cm and 4·lv°
robot init     the arm's seven joints offset 0.05·lv rad each (random signs and sizes)
               from the init state, before the settling steps
language       the instruction paraphrased (pick-and-place: "grab the X and put it in the
               Y" / "put the X into the Y" / "the X goes in the Y"; other tasks a polite
               or question form)
lighting       the lights dimmed by 25·lv %, tinted, turned by up to 0.3·lv
background     the floor's and the walls' materials tinted 30·lv % towards a random colour
noise          Gaussian pixel noise of σ = 8·lv grey levels on every camera image
layout         every movable object shifted 2·lv cm, one random direction, before settling
=============  ===========================================================================

Model edits (camera, lighting, background) are undone at the next reset; state edits (robot init,
layout) are applied after the init state is set, so the settling steps let objects come to rest.
LIBERO-PRO's variant suites (``libero_object_swap`` …) are perturbations of their own, run as tasks.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

from wamkit.runtime.eval.perturb import Perturbation, SceneEditor, _unit, edit_model, model_nominal, restore_model

CAMERA_SHIFT = {"agentview": 0.04, "robot0_eye_in_hand": 0.01}  # metres a level
_PICK_PLACE = re.compile(r"^pick up the (?P<x>.+?) and place it (?P<prep>in|on|into|onto) the (?P<y>.+)$")


def paraphrase(text: str, level: int) -> str:
    """Instruction ``text`` reworded, further at each level (1–3); the same words for the same input."""
    t = text.strip().rstrip(".")
    m = _PICK_PLACE.match(t.lower())
    if m:
        x, prep, y = m["x"], m["prep"], m["y"]
        return (f"grab the {x} and put it {prep} the {y}", f"put the {x} into the {y}" if prep in ("in", "into")
                else f"set the {x} onto the {y}", f"the {x} goes {prep} the {y}")[level - 1]
    return (f"please {t}", f"{t}, now", f"could you {t}?")[level - 1]


class LiberoSceneEditor:
    """Applies a :class:`Perturbation` to a LIBERO (robosuite) scene and undoes it."""

    def __init__(self, robosuite_env: Any, cameras: tuple[str, ...]) -> None:
        import mujoco

        self.env = robosuite_env
        m = self.model
        self.cameras = tuple(c[: -len("_image")] if c.endswith("_image") else c for c in cameras)
        self.cam_ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in self.cameras]
        robot = ("robot0_", "gripper0_", "mount0_")
        name = lambda b: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(b)) or ""  # noqa: E731
        self.mat_ids = sorted({int(m.geom_matid[g]) for g in range(m.ngeom) if m.geom_matid[g] >= 0
                               and m.body_rootid[m.geom_bodyid[g]] == 0 and not name(m.geom_bodyid[g]).startswith(robot)})
        self.free_qpos = [int(m.jnt_qposadr[j]) for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        self.arm_qpos = [int(i) for i in robosuite_env.robots[0]._ref_joint_pos_indexes]
        self.nominal = model_nominal(m)

    @property
    def model(self) -> Any:
        return self.env.sim.model._model

    def restore(self) -> None:
        restore_model(self.model, self.nominal)

    def edit_model(self, p: Perturbation, rng: np.random.Generator) -> None:
        """Camera, lighting and background: model edits, in place until the next :meth:`restore`."""
        self.restore()
        cams = [(cid, CAMERA_SHIFT.get(cam, 0.02)) for cam, cid in zip(self.cameras, self.cam_ids) if cid >= 0]
        edit_model(self.model, self.nominal, p, rng, cams, self.mat_ids)

    def edit_state(self, p: Perturbation, rng: np.random.Generator) -> bool:
        """Robot init and layout: the state after the init state is set; whether it changed."""
        import mujoco

        data = self.env.sim.data._data
        if p.axis == "robot_init":
            data.qpos[self.arm_qpos] += 0.05 * p.level * rng.uniform(-1, 1, size=len(self.arm_qpos))
        elif p.axis == "layout":
            d = _unit(rng, 2) * 0.02 * p.level
            for adr in self.free_qpos:
                data.qpos[adr:adr + 2] += d
        else:
            return False
        data.qvel[:] = 0
        mujoco.mj_forward(self.model, data)
        return True

    @staticmethod
    def instruction(p: Perturbation, default: str) -> str:
        return paraphrase(default, p.level) if p.axis == "language" else default

    noise = staticmethod(SceneEditor.noise)
    apply_noise = staticmethod(SceneEditor.apply_noise)


__all__ = ["CAMERA_SHIFT", "LiberoSceneEditor", "paraphrase"]
