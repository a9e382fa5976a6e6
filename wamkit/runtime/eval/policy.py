"""A trained wamkit checkpoint as a closed-loop policy.

``load_policy(path)`` takes a run directory (its newest checkpoint) or one checkpoint folder
(``runs/<name>/checkpoints/<step>``) and returns a :class:`WamPolicy`:

* observations go through the training pipeline — the run's cameras in the run's order,
  :func:`wamkit.runtime.data.windows.side_by_side` (the function training windows use), the run's
  latent codec, the run's prompt template and text encoder (each prompt encoded once), the
  checkpoint's normalisation statistics for state and actions;
* an action chunk ``[Ha, A]`` comes from :meth:`WorldActionModel.sample_actions`, i.e. the
  policy's inference mode (``cached`` for Fast-WAM / MT-WAM: one pass of the video backbone
  and branch fills the KV caches, then ``denoise_steps`` Euler steps of the action expert);
* the first ``replan`` actions of a chunk are executed, then the policy re-plans; with
  ``ensemble`` = m, every overlapping chunk's prediction for the current step is averaged
  with weights ``exp(−m·i)`` (i = 0 for the oldest chunk, as ACT's temporal ensembling).

Noise comes from torch's global generator: seed it (the harness does, per episode) for
reproducible rollouts.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wamkit.runtime.eval.protocol import Observation, PolicyError


class ImageSizeWarning(UserWarning):
    """Live camera images of another size than the run's training frames from that camera."""


def resolve_checkpoint(path: str | Path, verify: bool = True) -> tuple[Path, Path]:
    """``(run dir, checkpoint dir)`` for a run directory or a checkpoint folder (``PolicyError``
    otherwise); ``verify``: its files checked against their checksums first."""
    from wamkit.core.weights import CheckpointError
    from wamkit.runtime.train.checkpoint import resolve

    try:
        return resolve(path, verify_files=verify)
    except CheckpointError as exc:
        raise PolicyError(str(exc)) from None


class WamPolicy:
    """A wamkit checkpoint behind :class:`~wamkit.runtime.eval.protocol.Policy` (see module doc)."""

    def __init__(self, path: str | Path, device: str | torch.device = "cpu", replan: int | None = None,
                 ensemble: float | None = None, denoise_steps: int = 10, compile: bool = False,
                 verify: bool = True) -> None:
        from wamkit.core.config.presets import ConfigError
        from wamkit.core.weights import CheckpointError, load_strict
        from wamkit.runtime.data.normalize import Normalizer, StatsError
        from wamkit.runtime.train.checkpoint import read_run_config
        from wamkit.runtime.train.pipeline import FrozenEncoders
        from wamkit.runtime.wam import WorldActionModel

        self.run, self.checkpoint = resolve_checkpoint(path, verify)  # verify=False: a caller checked it
        try:
            self.config = cfg = read_run_config(self.run)
        except ConfigError as exc:
            raise PolicyError(f"{self.run}: its config no longer validates: {exc}") from None
        self.device = torch.device(device)
        self.model = WorldActionModel(cfg).to(self.device).eval()
        try:
            load_strict(self.model, self.checkpoint / "model.safetensors")
            self.normalizer = Normalizer.load(self.checkpoint / "normalization.json")
        except (CheckpointError, StatsError) as exc:
            raise PolicyError(str(exc)) from None
        if compile:  # the fast path: the prefill and the action denoising step as whole graphs
            from wamkit.runtime import compiled

            if why := compiled.compiler_problem(self.device.type):
                raise PolicyError(f"compile=True, but {why}")
            if self.model.inference_mode().cached_sampler:
                compiled.compile_sampler(self.model, self.device.type)
            else:  # joint / two-stage sampling: the transformer blocks
                compiled.compile_regions(self.model, self.device.type)
        self.encoders = FrozenEncoders(cfg, self.device, self.model.asm)
        self.codec = self.encoders.codec
        self.cameras = list(cfg.data.cameras)
        from wamkit.core.datasets import native_camera_sizes

        self.model_size = tuple(int(x) for x in cfg.data.image_size)  # what the model sees per camera
        # the size each camera is expected to deliver: its training frames', unless the caller that
        # feeds the policy declares others (the harness, an export); any size is fitted to model_size
        # (data.resize), one of another size than expected with one warning per camera (``encode``)
        self.image_sizes: dict[str, tuple[int, int]] = native_camera_sizes(cfg.data)
        self.image_size = self.image_sizes[self.cameras[0]]  # the harness renders every camera at it
        self._warned_sizes: set[str] = set()
        self.horizon = self.model.asm.geometry.action_horizon
        self.replan = int(replan or max(1, self.horizon // 2))
        if not 1 <= self.replan <= self.horizon:
            raise PolicyError(f"replan={self.replan}: must be between 1 and the action horizon {self.horizon}")
        self.ensemble = ensemble
        self.denoise_steps = denoise_steps
        self.name = cfg.name
        self.replan_ms: list[float] = []
        self.reset()

    def to(self, device: str | torch.device) -> "WamPolicy":
        """Move the model, the codec and the text encoder, and where inputs go, to ``device``."""
        self.device = torch.device(device)
        self.model.to(self.device)
        self.encoders.to(self.device)
        return self

    # ----------------------------------------------------------------- pipeline
    def prompt(self, task: str) -> torch.Tensor:
        """Text context ``[Lt, D]`` of the run's prompt for ``task`` (memory, disk cache, encoder)."""
        return self.encoders.prompt(self.config.data.prompt_template.format(task=task)).to(self.device)

    def encode(self, images: dict[str, torch.Tensor], tasks: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """``images[cam]`` float ``[B, 3, H, W]`` in [0, 1] and one task per sample → (reference
        latents ``[B, C, 1, h, w]``, text context ``[B, Lt, D]``)."""
        from wamkit.runtime.data.windows import side_by_side, to_model_range

        missing = [c for c in self.cameras if c not in images]
        if missing:
            raise PolicyError(f"observation lacks camera(s) {missing} (the run was trained on {self.cameras})")
        for c in self.cameras:
            got = tuple(int(x) for x in images[c].shape[-2:])
            if got != tuple(self.image_sizes[c]) and c not in self._warned_sizes:
                self._warned_sizes.add(c)
                warnings.warn(ImageSizeWarning(
                    f"{self.name}: camera {c!r} delivers {got[0]}x{got[1]} images, the policy expects "
                    f"{self.image_sizes[c][0]}x{self.image_sizes[c][1]} (its training frames); they are fitted to the model's "
                    f"{self.model_size[0]}x{self.model_size[1]} (data.resize={self.config.data.resize!r}) all the same, "
                    f"but what the model sees differs from training"), stacklevel=3)
        views = [images[c].to(self.device, torch.float32) for c in self.cameras]  # batch as the frame axis
        video = side_by_side(views, self.model_size, resize=self.config.data.resize)  # [3, B, H, C*W]
        video = video.transpose(0, 1)[:, :, None]  # batch as the frame axis -> [B, 3, 1, H, C*W]
        return self.encoders.encode_video(to_model_range(video)), torch.stack([self.prompt(t) for t in tasks])

    def inputs(self, images: dict[str, torch.Tensor], state: torch.Tensor, tasks: list[str]):
        """Model inputs from a batch (``state`` ``[B, S]`` in dataset units) → (reference latents,
        text, normalised proprio)."""
        ref, text = self.encode(images, tasks)
        return ref, text, self.normalizer.normalize(self.config.data.state_key, state.to(self.device, torch.float32))

    @torch.no_grad()
    def predict_normalized(self, images: dict[str, torch.Tensor], proprio: torch.Tensor,
                           tasks: list[str], generator=None) -> torch.Tensor:
        """Action chunks ``[B, Ha, A]`` in normalised units from normalised ``proprio`` ``[B, S]``:
        the model alone, for a caller that normalises itself (lerobot's processor pipelines).
        ``generator``: as :meth:`WorldActionModel.sample_actions` (None: torch's global one)."""
        ref, text = self.encode(images, tasks)
        return self.model.sample_actions(ref, text, proprio.to(self.device, torch.float32),
                                         steps=self.denoise_steps, generator=generator).float()

    @torch.no_grad()
    def predict_chunk(self, images: dict[str, torch.Tensor], state: torch.Tensor, tasks: list[str],
                      generator=None) -> torch.Tensor:
        """Action chunks ``[B, Ha, A]`` in dataset units."""
        t0 = time.perf_counter()
        proprio = self.normalizer.normalize(self.config.data.state_key, state.to(self.device, torch.float32))
        out = self.normalizer.unnormalize(self.config.data.action_key,
                                          self.predict_normalized(images, proprio, tasks, generator))
        self.replan_ms.append((time.perf_counter() - t0) * 1000)
        return out

    # ----------------------------------------------------------------- protocol
    def reset(self) -> None:
        self.queue = ActionQueue(self.replan, self.ensemble)

    @staticmethod
    def observation_batch(obs: Observation | list[Observation], cameras: list[str]
                          ) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """One observation (or a list) → (``images[cam]`` float ``[B, 3, H, W]`` in [0, 1], ``state`` ``[B, S]``)."""
        batch = obs if isinstance(obs, list) else [obs]
        images = {}
        for c in cameras:
            key = f"observation.images.{c}"
            imgs = []
            for o in batch:
                if key not in o:
                    raise PolicyError(f"observation has no {key!r} (have: {', '.join(sorted(o))})")
                img = np.asarray(o[key])
                if img.dtype != np.uint8 or img.ndim != 3 or img.shape[-1] != 3:
                    raise PolicyError(f"{key}: expected uint8 [H, W, 3], got {img.dtype} {list(img.shape)}")
                imgs.append(img)
            images[c] = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255.0
        state = torch.as_tensor(np.stack([np.asarray(o["observation.state"], dtype=np.float32) for o in batch]))
        return images, state

    def act(self, observation: Observation) -> np.ndarray:
        """One action ``float32 [A]``; re-plans every ``replan`` steps (noise from torch's global generator)."""
        if self.queue.needs_plan():
            images, state = self.observation_batch(observation, self.cameras)
            self.queue.add(self.predict_chunk(images, state, [observation.get("task", "")])[0].cpu().numpy())
        return self.queue.pop()

    @torch.no_grad()
    def plan_many(self, observations: list[Observation], generators: list[torch.Generator],
                  pad_to: int = 0) -> list[np.ndarray]:
        """Action chunks ``[Ha, A]`` (dataset units) for several episodes in one batched call.

        Episode ``i``'s noise comes from ``generators[i]``, so its chunk is the one it would get
        alone (up to float rounding) from a generator in the same state — the lockstep harness
        (:mod:`wamkit.runtime.eval.episode`) gives each episode a generator seeded like
        :meth:`act`'s global one. ``pad_to``: run the batch at that size (repeating the first
        observation, with noise from a throwaway generator), so an episode's chunk does not
        depend on how many others were re-planned with it (test: bit-equal in any company)."""
        from wamkit.core.flow import SampleNoise

        n = len(observations)
        if pad_to > n:
            observations = observations + [observations[0]] * (pad_to - n)
            generators = generators + [torch.Generator().manual_seed(0) for _ in range(pad_to - n)]
        images, state = self.observation_batch(observations, self.cameras)
        out = self.predict_chunk(images, state, [o.get("task", "") for o in observations], SampleNoise.of(generators))
        return list(out[:n].cpu().numpy())


class ActionQueue:
    """One episode's chunk bookkeeping: ask for a new chunk every ``replan`` steps, execute it, and
    with ``ensemble`` = m average every live chunk's action for the step with weights
    ``exp(−m·i)`` (i = 0 for the oldest chunk, ACT's temporal ensembling)."""

    def __init__(self, replan: int, ensemble: float | None = None) -> None:
        self.replan, self.ensemble = replan, ensemble
        self._chunks: list[tuple[int, np.ndarray]] = []  # (start step, [Ha, A])
        self._t = 0
        self._since: int | None = None

    def needs_plan(self) -> bool:
        return self._since is None or self._since >= self.replan

    def add(self, chunk: np.ndarray) -> None:
        self._chunks.append((self._t, chunk))
        self._chunks = [(s, c) for s, c in self._chunks if self._t - s < len(c)]
        if self.ensemble is None:
            self._chunks = self._chunks[-1:]
        self._since = 0

    def pop(self) -> np.ndarray:
        """This step's action ``float32 [A]``."""
        live = [(s, c) for s, c in self._chunks if self._t - s < len(c)]
        if self.ensemble is None or len(live) == 1:
            s, c = live[-1]
            action = c[self._t - s]
        else:
            w = np.exp(-self.ensemble * np.arange(len(live)))
            preds = np.stack([c[self._t - s] for s, c in live])
            action = (w[:, None] * preds).sum(0) / w.sum()
        self._t += 1
        self._since += 1
        return np.asarray(action, dtype=np.float32)


def load_policy(path: str | Path, **kwargs: Any) -> WamPolicy:
    """A wamkit run or checkpoint as a policy: ``load_policy("runs/mt-wam").act(observation)``.

    Keyword arguments go to :class:`WamPolicy` (``device``, ``replan``, ``ensemble``,
    ``denoise_steps``, ``compile``: the compiled fast path of :mod:`wamkit.runtime.compiled`)."""
    return WamPolicy(path, **kwargs)
