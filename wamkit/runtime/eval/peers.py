"""lerobot peers (ACT, Diffusion Policy, any lerobot policy trained with ``lerobot-train``) behind
the harness's :class:`~wamkit.runtime.eval.protocol.Policy` protocol.

:func:`load_peer` / :class:`LeRobotPeerPolicy` open a ``lerobot-train`` output (the
``pretrained_model`` folder: ``config.json``, ``model.safetensors``,
``policy_preprocessor.json``, ``policy_postprocessor.json`` and their state files; the run folder
or one of its checkpoint folders is accepted too and resolved to
``checkpoints/last/pretrained_model`` resp. ``<checkpoint>/pretrained_model``). The policy comes from
its class's ``from_pretrained`` and the normalisation from lerobot's saved processor pipelines
(``make_pre_post_processors(config, pretrained_path=...)``), so inputs and actions are scaled
exactly as in training.

Per step, :meth:`LeRobotPeerPolicy.act` turns the wamkit observation (``observation.images.<cam>``
uint8 ``[H, W, 3]``, ``observation.state`` float32 ``[S]``, ``task`` str, no batch dimension) into
a lerobot batch (each camera float ``[1, 3, H, W]`` in [0, 1], state ``[1, S]``, task ``[str]``),
runs the preprocessor, the policy's ``select_action`` (lerobot's own action queue, and for
Diffusion Policy its observation history) and the postprocessor, and returns the unnormalised
action as ``float32 [A]``. ``n_action_steps`` is overridden on load (default 8, wamkit's replan
interval) where the policy has it and does not ensemble.

Sampling policies (Diffusion Policy) draw noise: with ``seed`` (default 0) every call runs under a
forked torch RNG seeded from a generator that :meth:`~LeRobotPeerPolicy.reset` re-seeds, so an
episode is reproducible and the global RNG is left alone; ``seed=None`` uses the global RNG.

Speed: one ``act`` is all batch-1 small ops; on a shared 2-core CPU run it with one torch thread
(``torch.set_num_threads(1)``): with two under load a Diffusion replan went from ~0.07 s to
several seconds (thread oversubscription). The adapter does not change the process's threads.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from wamkit.runtime.eval.protocol import Observation, PolicyError

REQUIRED_FILES = ("config.json", "model.safetensors", "policy_preprocessor.json", "policy_postprocessor.json")
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
DEFAULT_N_ACTION_STEPS = 8
"""wamkit predicts 16-step chunks and replans every 8 steps."""


def resolve_pretrained_path(path: str | os.PathLike) -> Path:
    """The ``pretrained_model`` folder of ``path`` (itself, ``path/pretrained_model`` or
    ``path/checkpoints/last/pretrained_model``), or :class:`PolicyError`."""
    p = Path(path).expanduser()
    candidates = [p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"]
    for c in candidates:
        if c.is_dir() and all((c / f).is_file() for f in REQUIRED_FILES):
            return c.absolute()
    if not p.exists():
        why = "does not exist"
    elif not p.is_dir():
        why = "is not a folder"
    else:
        have = next((c for c in candidates if (c / "config.json").is_file()), p)
        missing = [f for f in REQUIRED_FILES if not (have / f).is_file()]
        why = f"lacks {', '.join(missing)}" + ("" if have == p else f" (in {have})")
    raise PolicyError(f"{p} is not a lerobot pretrained_model folder: it {why}. Expected the output of "
                      f"lerobot-train, e.g. <run>/checkpoints/last/pretrained_model with {', '.join(REQUIRED_FILES)}")


def _max_action_steps(cfg: Any) -> int | None:
    if getattr(cfg, "temporal_ensemble_coeff", None) is not None:
        return None  # ACT with temporal ensembling queries every step
    if hasattr(cfg, "chunk_size"):
        return int(cfg.chunk_size)
    if hasattr(cfg, "horizon"):
        return int(cfg.horizon) - int(getattr(cfg, "n_obs_steps", 1)) + 1
    return None


class LeRobotPeerPolicy:
    """A ``lerobot-train`` output driven through the harness's policy protocol."""

    def __init__(self, path: str | os.PathLike, *, n_action_steps: int | None = DEFAULT_N_ACTION_STEPS,
                 name: str | None = None, device: str = "cpu", seed: int | None = 0):
        self.path = resolve_pretrained_path(path)
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            import torch
            from lerobot.configs.policies import PreTrainedConfig
            from lerobot.policies.factory import get_policy_class, make_pre_post_processors
        except ImportError as e:  # pragma: no cover - lerobot is a dependency
            raise PolicyError(f"lerobot peers need lerobot installed: {e}") from e
        self._torch = torch
        try:
            cfg = PreTrainedConfig.from_pretrained(self.path)
        except Exception as e:
            raise PolicyError(f"{self.path}: cannot read the lerobot policy config: {e}") from e
        cfg.device = device
        if n_action_steps is not None and hasattr(cfg, "n_action_steps"):
            limit = _max_action_steps(cfg)
            if limit is not None:
                if not 1 <= n_action_steps <= limit:
                    raise PolicyError(f"{self.path}: n_action_steps={n_action_steps} does not fit this {cfg.type} "
                                      f"policy (1..{limit})")
                cfg.n_action_steps = int(n_action_steps)
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # lerobot prints "Loading weights from ..."
                self.policy = get_policy_class(cfg.type).from_pretrained(self.path, config=cfg)
            self.preprocessor, self.postprocessor = make_pre_post_processors(
                cfg, pretrained_path=str(self.path),
                preprocessor_overrides={"device_processor": {"device": device}})
        except Exception as e:
            raise PolicyError(f"{self.path}: cannot load the lerobot {cfg.type} policy: {e}") from e
        self.policy.eval()
        self.config = cfg
        image_keys = list(cfg.image_features)
        if not image_keys:
            raise PolicyError(f"{self.path}: the {cfg.type} policy reads no camera")
        self._image_keys = image_keys
        self.cameras = [k[len(IMAGE_PREFIX):] if k.startswith(IMAGE_PREFIX) else k for k in image_keys]
        self.image_sizes = {c: (int(cfg.image_features[k].shape[1]), int(cfg.image_features[k].shape[2]))
                            for c, k in zip(self.cameras, image_keys)}  # (C, H, W) features
        self.image_size = self.image_sizes[self.cameras[0]]  # the harness renders every camera at it
        state = cfg.robot_state_feature
        self.state_dim = int(state.shape[0]) if state is not None else None
        self.action_dim = int(cfg.action_feature.shape[0])
        self.name = name or cfg.type
        self.n_action_steps = getattr(cfg, "n_action_steps", None)
        self.seed = seed
        self._device = torch.device(device).type
        self._generator = torch.Generator()
        self.replan_ms: list[float] = []
        """Wall time of the calls that ran the model (every ``n_action_steps``-th from an episode's
        start; every call for a policy without an action queue or with temporal ensembling)."""
        self._every = (None if getattr(cfg, "temporal_ensemble_coeff", None) is not None
                       else self.n_action_steps)
        self._calls = 0
        self.reset()

    def __repr__(self) -> str:
        return (f"LeRobotPeerPolicy({self.name!r}, cameras={self.cameras}, image_size={self.image_size}, "
                f"n_action_steps={self.n_action_steps}, path={str(self.path)!r})")

    def reset(self) -> None:
        """Empty lerobot's action (and observation) queues; re-seed the sampling noise."""
        self.policy.reset()
        self.preprocessor.reset()
        self.postprocessor.reset()
        if self.seed is not None:
            self._generator.manual_seed(int(self.seed))
        self._calls = 0

    def to_batch(self, observation: Observation) -> dict[str, Any]:
        """The wamkit observation as a (pre-normalisation) lerobot batch of one."""
        torch = self._torch
        batch: dict[str, Any] = {}
        h, w = self.image_size
        for key in self._image_keys:
            if key not in observation:
                raise PolicyError(f"{self.name}: the observation has no {key!r} (it has {sorted(observation)})")
            img = np.asarray(observation[key])
            if img.shape != (h, w, 3):
                raise PolicyError(f"{self.name}: {key} must be uint8 [{h}, {w}, 3], got {img.dtype} {list(img.shape)}")
            t = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)
            t = t.float() / 255.0 if img.dtype == np.uint8 else t.float()
            batch[key] = t.unsqueeze(0)
        if self.state_dim is not None:
            if STATE_KEY not in observation:
                raise PolicyError(f"{self.name}: the observation has no {STATE_KEY!r}")
            state = np.asarray(observation[STATE_KEY], dtype=np.float32).reshape(-1)
            if state.shape != (self.state_dim,):
                raise PolicyError(f"{self.name}: {STATE_KEY} must be [{self.state_dim}], got {list(state.shape)}")
            batch[STATE_KEY] = torch.from_numpy(state).unsqueeze(0)
        batch["task"] = [str(observation.get("task", ""))]
        return batch

    def act(self, observation: Observation) -> np.ndarray:
        torch = self._torch
        t0 = time.perf_counter()
        replans = not self._every or self._calls % int(self._every) == 0
        self._calls += 1
        batch = self.to_batch(observation)
        with torch.inference_mode():
            batch = self.preprocessor(batch)
            if self.seed is None:
                action = self.policy.select_action(batch)
            else:
                call_seed = int(torch.randint(0, 2**62, (1,), generator=self._generator))
                with torch.random.fork_rng(devices=[] if self._device == "cpu" else None):
                    torch.manual_seed(call_seed)
                    action = self.policy.select_action(batch)
            action = self.postprocessor(action)
        out = action.detach().to("cpu", torch.float32).numpy().reshape(-1)
        if replans:
            self.replan_ms.append((time.perf_counter() - t0) * 1000)
        if out.shape != (self.action_dim,):
            raise PolicyError(f"{self.name}: expected one action [{self.action_dim}], got {list(action.shape)}")
        return out


def load_peer(path: str | os.PathLike, **kwargs: Any) -> LeRobotPeerPolicy:
    """:class:`LeRobotPeerPolicy` of a ``lerobot-train`` output (see there for ``kwargs``)."""
    return LeRobotPeerPolicy(path, **kwargs)


__all__ = ["LeRobotPeerPolicy", "load_peer", "resolve_pretrained_path"]
