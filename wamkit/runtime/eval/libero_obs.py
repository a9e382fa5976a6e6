"""LIBERO's observation and action conventions, as lerobot reads them (``lerobot.envs.libero`` +
``LiberoProcessorStep``), so a policy trained on lerobot's LIBERO datasets sees what it saw in
training:

=================================  ====================================================
wamkit key                         from the robosuite observation
=================================  ====================================================
``observation.images.image``       ``agentview_image`` rotated 180° (``[::-1, ::-1]``)
``observation.images.image2``      ``robot0_eye_in_hand_image`` rotated 180°
``observation.state`` float32 [8]  ``robot0_eef_pos`` (3) + axis-angle of
                                   ``robot0_eef_quat`` (x, y, z, w) (3) +
                                   ``robot0_gripper_qpos`` (2)
``task``                           the task's instruction
=================================  ====================================================

Actions are 7-d ``[dx, dy, dz, droll, dpitch, dyaw, gripper]`` for robosuite's OSC_POSE
controller in delta mode, each in ``[-1, 1]``; gripper ``-1`` opens, ``+1`` closes.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from wamkit.runtime.eval.libero_tasks import ACTION_DIM, CAMERAS, LiberoError

def quat2axisangle(quat: np.ndarray) -> np.ndarray:
    """Axis-angle ``[3]`` of a quaternion ``(x, y, z, w)`` (robosuite's convention), computed in
    float32 like lerobot's ``LiberoProcessorStep``."""
    q = np.asarray(quat, dtype=np.float32).reshape(-1)
    if q.shape != (4,):
        raise LiberoError(f"robot0_eef_quat has shape {np.shape(quat)}, expected (4,) (x, y, z, w)")
    w = np.clip(q[3], np.float32(-1.0), np.float32(1.0))
    den = np.sqrt(np.maximum(np.float32(1.0) - w * w, np.float32(0.0)))
    if den <= 1e-10:
        return np.zeros(3, dtype=np.float32)
    angle = np.float32(2.0) * np.arccos(w)
    return (q[:3] / den * angle).astype(np.float32)


def _vector(raw: Mapping[str, Any], key: str, n: int) -> np.ndarray:
    if key not in raw:
        raise LiberoError(f"raw LIBERO observation has no {key!r} (keys: {', '.join(sorted(raw))})")
    v = np.asarray(raw[key], dtype=np.float32).reshape(-1)
    if v.shape != (n,):
        raise LiberoError(f"{key} has shape {np.shape(raw[key])}, expected ({n},)")
    return v


def libero_state(raw: Mapping[str, Any]) -> np.ndarray:
    """float32 [8]: eef position (3), eef axis-angle (3), gripper finger qpos (2)."""
    pos = _vector(raw, "robot0_eef_pos", 3)
    quat = _vector(raw, "robot0_eef_quat", 4)
    grip = _vector(raw, "robot0_gripper_qpos", 2)
    return np.concatenate([pos, quat2axisangle(quat), grip]).astype(np.float32)


def map_observation(raw: Mapping[str, Any], task: str,
                    cameras: Mapping[str, str] | None = None) -> dict[str, Any]:
    """A robosuite/LIBERO observation dict -> wamkit's layout (:mod:`wamkit.runtime.eval.protocol`).

    Images are rotated 180° (LIBERO renders them upside down; lerobot's datasets store them
    rotated) and copied, uint8 ``[H, W, 3]``. ``cameras``: robosuite key -> wamkit camera key
    (default :data:`CAMERAS`).
    """
    out: dict[str, Any] = {}
    for src, dst in (CAMERAS if cameras is None else cameras).items():
        if src not in raw:
            raise LiberoError(f"raw LIBERO observation has no camera {src!r} "
                              f"(keys: {', '.join(sorted(raw))})")
        img = np.asarray(raw[src])
        if img.ndim != 3 or img.shape[2] != 3:
            raise LiberoError(f"{src} has shape {img.shape}, expected [H, W, 3]")
        if img.dtype != np.uint8:
            raise LiberoError(f"{src} is {img.dtype}, expected uint8")
        out[f"observation.images.{dst}"] = np.ascontiguousarray(img[::-1, ::-1])
    out["observation.state"] = libero_state(raw)
    out["task"] = str(task)
    return out


def map_action(action: Any) -> np.ndarray:
    """A policy action (dataset units) -> the float64 [7] robosuite's OSC_POSE controller takes,
    clipped to its ``[-1, 1]`` range. lerobot's LIBERO datasets store this action unchanged."""
    a = np.asarray(action, dtype=np.float64)
    if a.ndim == 2 and a.shape[0] == 1:
        a = a[0]
    if a.shape != (ACTION_DIM,):
        raise LiberoError(f"LIBERO action has shape {np.shape(action)}, expected ({ACTION_DIM},): "
                          f"[dx, dy, dz, droll, dpitch, dyaw, gripper]")
    if not np.all(np.isfinite(a)):
        raise LiberoError(f"LIBERO action is not finite: {a}")
    return np.clip(a, -1.0, 1.0)
