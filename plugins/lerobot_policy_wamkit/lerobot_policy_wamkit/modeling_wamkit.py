"""``WamkitPolicy``: a wamkit checkpoint behind lerobot's ``PreTrainedPolicy``.

lerobot's factory loads it from a pretrained folder (``wamkit export``): ``from_pretrained``
builds the policy from ``config.json`` and then (``_load_as_safetensor``) opens the folder as a
wamkit checkpoint with :class:`wamkit.runtime.eval.policy.WamPolicy` — the run's config, the
strict weight load, its codec and text encoder. Batches are lerobot's, after the preprocessor:

=================================  ====================================================
``observation.images.<camera>``    float ``[B, 3, h, w]`` in [0, 1] (every camera the run reads, any
                                   size: fitted to the run's image size as in training, ``data.resize``;
                                   ``config.camera_keys`` names another key for a camera)
``observation.state``              ``[B, S]``, already normalised (``wamkit_normalize_state``)
``task``                           a string or one per sample
=================================  ====================================================

``predict_action_chunk`` returns ``[B, chunk_size, A]`` and ``select_action`` ``[B, A]``, both in
the run's normalised action units (the postprocessor's ``wamkit_unnormalize_action`` maps them
to dataset units); ``select_action`` queues the first ``n_action_steps`` actions of a chunk,
``reset`` empties the queue. Noise comes from torch's global generator, as in ``WamPolicy``.
"""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import OBS_IMAGES, OBS_STATE

from lerobot_policy_wamkit.configuration_wamkit import WamkitConfig


REFUSAL = ("lerobot-train cannot train a wamkit policy: a World Action Model needs its latent codec fitted on the "
           "dataset's frames before the first step and its teachers' targets per video window, phases lerobot's "
           "trainer does not have; train with `wamkit train --preset fast-wam --set 'data.datasets=[{repo_id: "
           "REPO_ID}]'` (or --preset mt-wam), then `wamkit export` the run for lerobot-eval and the policy server")


class TrainingRefused(SystemExit):
    """Raised where lerobot's trainer asks for the parameters to optimise: the process exits with the
    one-line reason (exit status 1), not a traceback about an empty parameter list."""

    def __init__(self, message: str) -> None:
        super().__init__(message)


class WamkitPolicy(PreTrainedPolicy):
    """A wamkit World Action Model as a lerobot policy (see module doc)."""

    config_class = WamkitConfig
    name = "wamkit"

    def __init__(self, config: WamkitConfig, **kwargs: Any) -> None:
        super().__init__(config)
        config.validate_features()
        self.wam = None  # the WamPolicy, attached when the weights load (from_pretrained)
        self._queue: deque[torch.Tensor] = deque()

    # ------------------------------------------------------------------ loading
    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, force_download: bool = False,
                        proxies: dict | None = None, token: str | bool | None = None,
                        cache_dir: str | Path | None = None, local_files_only: bool = False,
                        revision: str | None = None, **kwargs: Any) -> "WamkitPolicy":
        """As lerobot's, but a Hub repo id is fetched whole first (``snapshot_download``: the
        wamkit checkpoint is the folder, not only ``model.safetensors``; offline, from the local
        Hub cache), then loaded as a local folder."""
        if not Path(pretrained_name_or_path).is_dir():
            from huggingface_hub import snapshot_download

            pretrained_name_or_path = snapshot_download(
                str(pretrained_name_or_path), revision=revision, cache_dir=cache_dir, force_download=force_download,
                proxies=proxies, token=token, local_files_only=local_files_only)
        return super().from_pretrained(pretrained_name_or_path, force_download=force_download, proxies=proxies,
                                       token=token, cache_dir=cache_dir, local_files_only=local_files_only,
                                       revision=revision, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: "WamkitPolicy", model_file: str, map_location: str,
                            strict: bool) -> "WamkitPolicy":
        model.attach(Path(model_file).parent, map_location)
        return model

    def attach(self, folder: str | Path, device: str | torch.device = "cpu") -> None:
        """Open ``folder`` (a wamkit checkpoint folder, e.g. a ``wamkit export`` output) for inference."""
        from wamkit.interop import WamPolicy

        cfg = self.config
        wam = WamPolicy(folder, device=device, replan=cfg.n_action_steps, denoise_steps=cfg.denoise_steps,
                        compile=cfg.compile)
        if wam.horizon != cfg.chunk_size:
            raise ValueError(f"{folder}: policy.chunk_size={cfg.chunk_size}, but the wamkit run predicts "
                             f"{wam.horizon} actions per chunk")
        unknown = sorted(set(cfg.camera_keys) - set(wam.cameras))
        if unknown:
            raise ValueError(f"{folder}: policy.camera_keys renames camera(s) {unknown}; the wamkit run's cameras "
                             f"are {wam.cameras}")
        want = sorted(cfg.camera_key(c) for c in wam.cameras)
        if sorted(cfg.image_features) != want:
            raise ValueError(f"{folder}: policy.input_features lists cameras {sorted(cfg.image_features)}, the wamkit "
                             f"run reads {want}")
        for c in wam.cameras:  # the sizes the export declared (lerobot's server resizes to them)
            wam.image_sizes[c] = tuple(int(x) for x in cfg.image_features[cfg.camera_key(c)].shape[-2:])
        self.wam = wam
        self.model = wam.model  # a registered submodule: .to(), .eval(), parameters() as for any policy

    def to(self, *args: Any, **kwargs: Any) -> "WamkitPolicy":
        """As ``nn.Module.to``; a device change also moves the codec and text encoder (lerobot's
        policy server moves a loaded policy to the client's device)."""
        device = torch._C._nn._parse_to(*args, **kwargs)[0]
        out = super().to(*args, **kwargs)
        if device is not None and self.wam is not None and torch.device(device) != self.wam.device:
            self.wam.to(device)
        return out

    def _wam(self):
        if self.wam is None:
            raise RuntimeError("WamkitPolicy has no weights: load it with WamkitPolicy.from_pretrained(folder) "
                               "(a `wamkit export` folder); a wamkit model trains with `wamkit train`")
        return self.wam

    # ------------------------------------------------------------------ lerobot interface
    def get_optim_params(self) -> dict:
        """Only a trainer asks for these: ``lerobot-train`` is refused in one line (:class:`TrainingRefused`)."""
        raise TrainingRefused(REFUSAL)

    def reset(self) -> None:
        self._queue.clear()

    def forward(self, batch: dict[str, torch.Tensor]):
        raise TrainingRefused(REFUSAL)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        """``[B, chunk_size, A]`` normalised actions for a preprocessed batch."""
        wam = self._wam()
        images = {}
        for c in wam.cameras:
            key = self.config.camera_key(c)
            if key not in batch:
                raise KeyError(f"batch has no {key!r} (have: {', '.join(sorted(batch))})")
            images[c] = batch[key]
        state = batch[OBS_STATE]
        task = batch.get("task", "")
        tasks = [task] * state.shape[0] if isinstance(task, str) else list(task)
        return wam.predict_normalized(images, state, tasks)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        """``[B, A]``: the next queued action; a new chunk when the queue is empty."""
        if not self._queue:
            chunk = self.predict_action_chunk(batch)[:, :self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))
        return self._queue.popleft()
