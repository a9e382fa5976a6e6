"""A scripted LIBERO expert reading the simulator's object poses (privileged state): the oracle of
``wamkit eval --env libero --checkpoint expert`` and the recorder of a scripted demonstration set.

For a pick-and-place task (``obj_of_interest`` = [object, container], LIBERO-Object's "pick up the X
and place it in the basket"): approach above the object, descend, close, lift, carry above the
container, lower, open. Actions are LIBERO's 7-d OSC_POSE deltas in ``[-1, 1]`` (×0.05 m per control
step for position); orientation is held (zero rotation deltas), the gripper pointing down.

It reads ``observation.state`` (eef position first) and ``observation.environment_state``: the world
positions of the objects of interest, 3 each (:class:`~wamkit.runtime.eval.libero.LiberoEnv`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

EXPERT_SUITES = ("libero_object",)
"""Suites whose every task is a pick-and-place of ``obj_of_interest[0]`` into ``obj_of_interest[1]``."""

STEP = 0.05
"""Metres per unit of a position action (robosuite's OSC_POSE ``output_max``)."""


class PickPlaceExpert:
    """Phases: approach → descend → grasp → lift → carry → lower → release (see the module doc)."""

    name = "expert"
    cameras: list[str] = []
    image_size = (128, 128)

    def __init__(self, hover: float = 0.10, grasp_dz: float = 0.005, carry_z: float = 0.30,
                 release_dz: float = 0.12, gain: float = 1.5) -> None:
        self.hover, self.grasp_dz, self.carry_z, self.release_dz, self.gain = hover, grasp_dz, carry_z, release_dz, gain
        self.replan_ms: list[float] = []
        self.reset()

    def reset(self) -> None:
        self.phase, self.t_phase = "approach", 0

    def _to(self, phase: str) -> None:
        self.phase, self.t_phase = phase, 0

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        eef = np.asarray(observation["observation.state"][:3], dtype=np.float64)
        env = np.asarray(observation["observation.environment_state"], dtype=np.float64)
        obj, box = env[:3], env[3:6]
        self.t_phase += 1
        grip = -1.0
        if self.phase == "approach":
            goal = obj + (0, 0, self.hover)
            if np.linalg.norm(goal - eef) < 0.01 or self.t_phase > 80:
                self._to("descend")
        if self.phase == "descend":
            goal = obj + (0, 0, self.grasp_dz)
            if abs(goal[2] - eef[2]) < 0.008 or self.t_phase > 40:
                self._to("grasp")
        if self.phase == "grasp":
            goal, grip = eef.copy(), 1.0
            if self.t_phase > 12:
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
            goal, grip = box + (0, 0, self.release_dz), 1.0
            if abs(goal[2] - eef[2]) < 0.01 or self.t_phase > 40:
                self._to("release")
        if self.phase == "release":
            goal = eef + (0, 0, 0.01 if self.t_phase > 8 else 0.0)
        move = np.clip(self.gain * (goal - eef) / STEP, -1.0, 1.0)
        return np.array([*move, 0.0, 0.0, 0.0, grip], dtype=np.float32)
