"""A scripted LIBERO expert reading the simulator's object boxes (privileged state): the oracle of
``wamkit eval --env libero --checkpoint expert`` and the recorder of a scripted demonstration set.

For a pick-and-place task (``obj_of_interest`` = [object, container], LIBERO-Object's "pick up the X
and place it in the basket"): turn the gripper so it closes across the object's narrower side,
approach above the object, descend (as far as the palm allows on a tall object), close, lift, carry
above the container, lower, open. Actions are LIBERO's 7-d OSC_POSE deltas in ``[-1, 1]`` (×0.05 m
and ×0.5 rad per control step); roll and pitch are held, the gripper pointing down.

It reads ``observation.state`` (eef position, eef axis-angle) and ``observation.environment_state``:
per object of interest the centre and half extents of its collision box, 6 each
(:meth:`~wamkit.runtime.eval.libero.LiberoEnv.environment_state`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

EXPERT_SUITES = ("libero_object",)
"""Suites whose every task is a pick-and-place of ``obj_of_interest[0]`` into ``obj_of_interest[1]``; their
LIBERO-PRO variants (``libero_object_swap``, ``_lan``, ``_with_mug``...) too (:func:`covers`)."""


def covers(suite: str) -> bool:
    """Whether the expert handles ``suite``: one of :data:`EXPERT_SUITES` or a variant of one."""
    return any(suite == s or suite.startswith(s + "_") for s in EXPERT_SUITES)


def expert_coverage() -> str:
    """What the expert covers, in words (for refusals)."""
    whose = "its" if len(EXPERT_SUITES) == 1 else "their"
    return f"{', '.join(EXPERT_SUITES)} and {whose} variant suites (e.g. {EXPERT_SUITES[0]}_swap)"

STEP, TURN = 0.05, 0.5
"""Metres / radians per unit of a position / rotation action (robosuite's OSC_POSE ``output_max``)."""
OPEN = 0.075
"""What the Panda gripper straddles with its fingers open (m); its fingers slide along the hand's y axis."""
PALM = 0.035
"""How far below an object's top the eef site can go before the palm touches it (m)."""


def _yaw(rotvec: np.ndarray) -> float:
    """Heading of the hand's x axis (the fingers close across it, along y) from an axis-angle ``[3]``."""
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-9:
        return 0.0
    k = rotvec / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class PickPlaceExpert:
    """Phases: approach (and turn) → descend → grasp → lift → carry → lower → release."""

    name = "expert"
    cameras: list[str] = []
    image_size = (128, 128)

    def __init__(self, hover: float = 0.10, carry_z: float = 0.30, release_dz: float = 0.12,
                 gain: float = 1.5) -> None:
        self.hover, self.carry_z, self.release_dz, self.gain = hover, carry_z, release_dz, gain
        self.replan_ms: list[float] = []
        self.reset()

    def reset(self) -> None:
        self.phase, self.t_phase, self.yaw_goal, self.trail = "approach", 0, None, []

    def _to(self, phase: str) -> None:
        self.phase, self.t_phase = phase, 0

    def _grasp_z(self, centre: np.ndarray, half: np.ndarray) -> float:
        return float(max(centre[2], centre[2] + half[2] - PALM))

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        state = np.asarray(observation["observation.state"], dtype=np.float64)
        eef, yaw = state[:3], _yaw(state[3:6])
        env = np.asarray(observation["observation.environment_state"], dtype=np.float64)
        centre, half, box = env[0:3], env[3:6], env[6:9]
        if self.yaw_goal is None:  # close across the narrower horizontal side (pointing down, the fingers close
            # along world y at the start heading; turn a quarter when the object is narrower along x)
            self.yaw_goal = _wrap(yaw + (np.pi / 2 if half[1] > half[0] and 2 * half[0] < OPEN else 0.0))
        self.t_phase += 1
        self.trail = (self.trail + [eef[2]])[-6:]
        grip = -1.0
        if self.phase == "approach":
            goal = centre + (0, 0, half[2] + self.hover)
            if (np.linalg.norm(goal - eef) < 0.01 and abs(_wrap(self.yaw_goal - yaw)) < 0.05) or self.t_phase > 80:
                self._to("descend")
        if self.phase == "descend":
            goal = np.array([centre[0], centre[1], self._grasp_z(centre, half)])
            stalled = self.t_phase > 6 and self.trail[0] - eef[2] < 0.002  # resting on something
            if abs(goal[2] - eef[2]) < 0.006 or stalled or self.t_phase > 40:
                self._to("grasp")
        if self.phase == "grasp":
            goal, grip = eef.copy(), 1.0
            if self.t_phase > 15:
                self._to("lift")
        if self.phase == "lift":
            goal, grip = np.array([eef[0], eef[1], self.carry_z]), 1.0
            if eef[2] > self.carry_z - 0.02 or self.t_phase > 60:
                self._to("carry")
        if self.phase == "carry":
            goal, grip = np.array([box[0], box[1], self.carry_z]), 1.0
            if np.linalg.norm((goal - eef)[:2]) < 0.015 or self.t_phase > 100:
                self._to("lower")
        if self.phase == "lower":
            goal, grip = np.array([box[0], box[1], box[2] + half[2] + self.release_dz]), 1.0
            if abs(goal[2] - eef[2]) < 0.01 or self.t_phase > 40:
                self._to("release")
        if self.phase == "release":
            goal = eef + (0, 0, 0.01 if self.t_phase > 8 else 0.0)
        move = np.clip(self.gain * (goal - eef) / STEP, -1.0, 1.0)
        turn = float(np.clip(2.0 * _wrap(self.yaw_goal - yaw) / TURN, -1.0, 1.0))
        return np.array([*move, 0.0, 0.0, turn, grip], dtype=np.float32)
