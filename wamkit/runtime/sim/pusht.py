"""Push-T (``gym-pusht``): wamkit's second simulator — a 2-d pusher (the agent, a disc driven to
the action's target position by a PD controller) pushes a T-shaped block onto a fixed T-shaped
goal; success is ≥ 95 % overlap. Another shape than Meta-World: one top-down camera, 2-d state
(the agent's position, pixels of a 512 × 512 board) and 2-d actions (target positions), 10 fps.

:class:`PushTSim` wraps the gym env with the observation layout of :mod:`wamkit.runtime.eval.protocol`
(``observation.images.top`` uint8 [H, W, 3], ``observation.state`` float32 [2]) plus
``observation.environment_state`` (agent x, y, block x, y, angle) for the scripted pusher.
:class:`ScriptedPusher` is that pusher: it picks the point of the block's outline whose goal
position is farthest behind it, walks round the block to it and pushes it toward its goal
(gym-pusht ships no expert). :mod:`wamkit.runtime.data.pusht` records it into a LeRobot dataset.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np

TASK = "pusht"
TASK_TEXT = "Push the T-shaped block onto the T-shaped target."
CAMERA = "top"
FPS = 10
"""gym-pusht's control rate (one action per rendered frame)."""
MAX_STEPS = 300
"""gym-pusht's episode limit."""
IMAGE_SIZE = (96, 96)
"""gym-pusht's observation size (height, width): the recorder's and the evaluator's default."""
GOAL = np.array([256.0, 256.0, np.pi / 4])
AGENT_RADIUS = 15.0


def make_gym_env(image_size: Sequence[int] = IMAGE_SIZE, max_steps: int = MAX_STEPS, obs_type: str = "pixels_agent_pos"):
    """The gym-pusht env rendering ``image_size`` (height, width) pixels, truncating at ``max_steps``
    (``obs_type="state"``: observations without pixels; ``env.unwrapped._render()`` renders them)."""
    import warnings

    import gymnasium as gym

    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    h, w = (int(x) for x in image_size)
    with warnings.catch_warnings():  # pygame's pkg_resources deprecation note, on its first import
        warnings.filterwarnings("ignore", category=UserWarning, message=".*pkg_resources.*")
        import gym_pusht  # noqa: F401  (registers gym_pusht/PushT-v0)

        return gym.make("gym_pusht/PushT-v0", obs_type=obs_type, render_mode="rgb_array",
                        observation_width=w, observation_height=h, max_episode_steps=int(max_steps))


class PushTSim:
    """Push-T with wamkit's observation layout; ``reset(seed)`` draws the start state from ``seed``.

    ``lazy``: the camera renders when its image is first read
    (:class:`~wamkit.core.observation.LazyObservation`; evaluation), not after every step
    (the recorder, which keeps every frame)."""

    def __init__(self, image_size: Sequence[int] = IMAGE_SIZE, max_steps: int = MAX_STEPS, lazy: bool = False) -> None:
        from wamkit.core.observation import FrameClock

        self.env = make_gym_env(image_size, max_steps, obs_type="state")  # pixels: rendered by _pixels
        self.image_size = tuple(int(x) for x in image_size)
        self.max_steps = max_steps
        self.instruction = TASK_TEXT
        self.clock = FrameClock(lazy)
        self._t = 0

    def environment_state(self) -> np.ndarray:
        u = self.env.unwrapped
        return np.array([*u.agent.position, *u.block.position, u.block.angle], dtype=np.float32)

    def _pixels(self) -> np.ndarray:
        """What gym-pusht's ``pixels`` observation holds for the state now (its ``_render()``)."""
        return np.ascontiguousarray(self.env.unwrapped._render(), dtype=np.uint8)

    def _observation(self, obs: np.ndarray) -> dict[str, Any]:
        ready = {"observation.state": np.asarray(obs[:2], dtype=np.float32),  # gym-pusht's agent_pos
                 "observation.environment_state": self.environment_state(), "task": self.instruction}
        return self.clock.observe(ready, {f"observation.images.{CAMERA}": self._pixels})

    def reset(self, seed: int) -> dict[str, Any]:
        self.clock.advance()
        obs, _ = self.env.reset(seed=int(seed) % 2**32)
        self._t = 0
        return self._observation(obs)

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], bool, bool, dict[str, Any]]:
        """``(observation, success, done, info)``; ``info["coverage"]``: the block's overlap with the
        goal; ``info["reward"]``: gym-pusht's reward, coverage / 0.95 clipped to [0, 1] (lerobot's)."""
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(2), 0.0, 512.0)
        self.clock.advance()
        obs, reward, terminated, truncated, info = self.env.step(a)
        info["reward"] = float(reward)
        self._t += 1
        done = bool(terminated or truncated) or self._t >= self.max_steps
        return self._observation(obs), bool(info["is_success"]), done, info

    def close(self) -> None:
        self.clock.close()
        self.env.close()


_T = np.array([(-60.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0), (15.0, 120.0), (-15.0, 120.0),
               (-15.0, 30.0), (-60.0, 30.0)])
"""The T's outline in the block's own frame (gym-pusht's ``add_tee`` at scale 30)."""


def _outline(n_per_edge: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Points on the T's outline in the block's own frame and their outward normals ``[P, 2]``."""
    poly = _T
    nxt = np.roll(poly, -1, axis=0)
    ccw = np.sum(poly[:, 0] * nxt[:, 1] - nxt[:, 0] * poly[:, 1]) > 0
    pts, normals = [], []
    for a, b in zip(poly, nxt):
        edge = b - a
        n = (np.array([edge[1], -edge[0]]) if ccw else np.array([-edge[1], edge[0]])) / np.linalg.norm(edge)
        for t in (np.arange(n_per_edge) + 0.5) / n_per_edge:
            pts.append(a + t * edge)
            normals.append(n)
    return np.array(pts), np.array(normals)


def _pose(local: np.ndarray, x: float, y: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return local @ np.array([[c, s], [-s, c]]) + np.array([x, y])


class ScriptedPusher:
    """A scripted Push-T expert over ``observation.environment_state`` (no learning, no search).

    Each decision picks the outline point ``p`` (normal ``n``) that maximises how far its goal
    position lies *into* the block from its side (``(g(p) − p) · (−n)``, so pushing there moves
    it toward its goal), walks round the block to ``p + n·(radius + gap)`` (on a circle about the
    block when the straight way is blocked) and pushes through ``p`` toward ``g(p)`` for a few
    steps before deciding again. Targets move at most ``max_step`` pixels per step.
    """

    cameras: list[str] = []
    image_size = IMAGE_SIZE

    def __init__(self, push_steps: int = 6, max_step: float = 22.0, seed: int = 0) -> None:
        self.name = "scripted-pusher"
        self.pts, self.normals = _outline()
        self.push_steps, self.max_step, self.seed = push_steps, max_step, seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)  # ties broken alike in every episode
        self._contact: int | None = None
        self._pushing = self._walking = 0

    def _choose(self, block: np.ndarray) -> int:
        now = _pose(self.pts, *block)
        goal = _pose(self.pts, *GOAL)
        normals = _pose(self.normals, 0.0, 0.0, block[2])
        gain = np.einsum("ij,ij->i", goal - now, -normals)
        return int(np.argmax(gain + self.rng.uniform(0, 1e-3, len(gain))))

    def act(self, observation: dict[str, Any]) -> np.ndarray:
        state = np.asarray(observation["observation.environment_state"], dtype=np.float64)
        agent, block = state[:2], state[2:5]
        if self._contact is None or self._pushing >= self.push_steps or self._walking > 60:
            self._contact, self._pushing, self._walking = self._choose(block), 0, 0
        self._walking += 1
        i = self._contact
        p = _pose(self.pts[i:i + 1], *block)[0]
        n = _pose(self.normals[i:i + 1], 0.0, 0.0, block[2])[0]
        g = _pose(self.pts[i:i + 1], *GOAL)[0]
        stand = p + n * (AGENT_RADIUS + 6.0)
        centre = _pose(np.array([[0.0, 45.0]]), *block)[0]
        if self._pushing or np.linalg.norm(agent - stand) < 8.0:
            self._pushing += 1
            push = g - p
            target = p + push / max(np.linalg.norm(push), 1e-6) * min(np.linalg.norm(push), 30.0)
        elif self._blocked(agent, stand, block):
            target = self._round(agent, stand, centre)
        else:
            target = stand
        step = target - agent
        dist = np.linalg.norm(step)
        if dist > self.max_step:
            target = agent + step / dist * self.max_step
        return np.clip(target, 0.0, 512.0).astype(np.float32)

    def _blocked(self, agent: np.ndarray, stand: np.ndarray, block: np.ndarray) -> bool:
        """Would the disc, going straight from ``agent`` to ``stand``, touch the block?"""
        from shapely.geometry import LineString, Polygon

        body = Polygon(_pose(_T, *block)).buffer(AGENT_RADIUS + 2.0)
        return bool(LineString([agent, stand]).intersects(body))

    @staticmethod
    def _round(agent: np.ndarray, stand: np.ndarray, centre: np.ndarray, radius: float = 105.0) -> np.ndarray:
        """The next waypoint on a circle about the block, going the short way round toward ``stand``."""
        a0 = np.arctan2(*(agent - centre)[::-1])
        a1 = np.arctan2(*(stand - centre)[::-1])
        turn = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
        a = a0 + np.clip(turn, -0.5, 0.5)
        return centre + radius * np.array([np.cos(a), np.sin(a)])
