"""Closed-loop evaluation: policies, simulated environments, the episode harness and the
robustness suite.

Every policy the harness drives — a wamkit checkpoint, a lerobot peer (ACT, Diffusion
Policy) — implements :class:`~wamkit.runtime.eval.protocol.Policy`: ``reset()`` at the start of an
episode, then ``act(observation)`` once per environment step.
"""

from wamkit.runtime.eval.protocol import Observation, Policy, PolicyError

__all__ = ["Observation", "Policy", "PolicyError"]
