"""Interfaces of the components that turn data into model inputs and targets: the frozen
latent codec and text encoder, teachers, and field producers. Re-exported by
:mod:`wamkit.core.interfaces`."""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, Callable, ClassVar, Mapping, Optional

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from wamkit.core.config.paths import LocalPath
from wamkit.core.component import BuildContext, CodecGeometry, Component, ComponentConfig


class Frozen(nn.Module):
    """A module that is never trained: ``train()`` is a no-op, gradients are off."""

    def freeze(self) -> "Frozen":
        """Turn gradients off and switch to eval mode; returns ``self`` (the core calls it after ``build``)."""
        for p in self.parameters():
            p.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True) -> "Frozen":  # noqa: D401
        """A no-op: a frozen component stays in eval mode whatever ``mode`` says."""
        return super().train(False)


class LatentCodec(Frozen, Component):
    """Frozen video encoder/decoder between pixels and latents.

    ``encode``: video ``[B, 3, T, H, W]`` in [-1, 1] → latents ``[B, C, T', H/s, W/s]``
    with ``T' = 1 + (T - 1) // temporal_factor`` (causal: the first frame alone).
    """

    kind = "latent_codec"
    channels: int
    spatial_factor: int
    temporal_factor: int
    cache_latents: bool = True
    """Whether training caches each window's latents when ``data.cache_latents`` is unset: yes for a
    codec that costs more to run than a cache read (a network); an exact reshape says no."""

    @classmethod
    def declared(cls, config: ComponentConfig) -> "CodecGeometry":
        """Channels and compression factors under ``config``, without building the codec
        (geometry and ``wamkit check`` use this). The default reads the class attributes,
        so a codec whose factors are configurable must override it; a built instance must
        report the same values (a contract check)."""
        return CodecGeometry(cls.channels, cls.spatial_factor, cls.temporal_factor)

    def latent_frames(self, frames: int) -> int:
        """Latent frames of a video of ``frames`` frames: ``1 + (frames - 1) // temporal_factor``."""
        return 1 + (frames - 1) // self.temporal_factor

    @abstractmethod
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        """Video ``[B, 3, T, H, W]`` in [-1, 1] → latents ``[B, C, T', H/s, W/s]`` (normalised as the model sees them)."""

    @abstractmethod
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Latents ``[B, C, T', h, w]`` → video ``[B, 3, T, h·s, w·s]`` in [-1, 1] (``wamkit imagine``, ``codec train``)."""


class FitRecipe(BaseModel):
    """What the core reads of a fitted codec's training recipe (a codec's recipe adds its own fields)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    steps: int = Field(default=2000, gt=0, description="Optimiser steps.")
    windows: int = Field(default=600, gt=0, description="Training windows read from the dataset (evenly spread).")
    holdout_every: int = Field(default=10, ge=2, description=(
        "Every n-th episode is held out of fitting; the reconstruction PSNR is reported on it."))
    seed: int = Field(default=0, description="Seed of the initialisation, crops and noise.")


class FittedCodecConfig(ComponentConfig):
    """Config of a :class:`FittedCodec`: its ``weights`` file, or null to fit with ``fit``."""

    weights: Optional[LocalPath] = Field(default=None, description=(
        "Local safetensors file of trained weights + latent statistics (`wamkit codec train` writes one); "
        "null: fitted on the training data on first use and cached by dataset content and this config."))
    fit: FitRecipe = Field(default_factory=FitRecipe, description="Training recipe used when `weights` is null.")


class FittedCodec(LatentCodec):
    """A latent codec trained on the training data's own frames before a model uses it.

    With ``config.weights`` null, training (and ``wamkit codec train``) collects ``fit.windows``
    windows of the dataset (every ``fit.holdout_every``-th episode held out), calls :meth:`fit`,
    caches the weights by dataset content and config, and builds the codec from them; the run
    keeps a copy (``codec.safetensors``). ``Config`` derives from :class:`FittedCodecConfig`.
    """

    @classmethod
    @abstractmethod
    def fit(cls, config: FittedCodecConfig, video: torch.Tensor, log: Callable[[str], None],
            holdout: torch.Tensor | None = None, progress: Any = None) -> tuple["FittedCodec", dict[str, float]]:
        """Train on windows ``video`` ``[N, 3, T, H, W]`` in [-1, 1]; ``(codec, report)``. The report
        holds at least ``fit_seconds`` and ``psnr_train`` (``psnr_holdout`` when ``holdout`` is
        given). ``progress`` (a ``wamkit.core.progress.Progress``) is told of every step."""


class TextEncoder(Frozen, Component):
    """Frozen text encoder: prompts → context ``[B, max_len, dim]`` and mask ``[B, max_len]``."""

    kind = "text_encoder"
    dim: int
    max_len: int

    @classmethod
    def width_of(cls, config: ComponentConfig) -> int:
        """Width of the token states under ``config``, without loading the encoder (``model.dims.text_dim``
        must equal it); the default reads the class attribute ``dim``."""
        return int(cls.dim)

    @abstractmethod
    def encode(self, prompts: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Prompts → (context ``[B, max_len, dim]``, boolean mask ``[B, max_len]``; True: a real token)."""


class Teacher(Frozen, Component):
    """Frozen target extractor: frames ``[B, 1+P, 3, H, W]`` in [0, 1] → named targets.

    ``outputs`` maps each produced key to its per-sample shape (without B), e.g.
    ``{"tracks": (P, G, 2), "visible": (P, G)}``.
    """

    kind = "teacher"
    inputs: ClassVar[str] = "rgb"
    """What ``extract`` reads: ``"rgb"`` frames ``[B, 1+P, 3, H, W]`` in [0, 1], or ``"depth"``
    frames ``[B, 1+P, 1, H, W]`` in metres (needs ``data.depth``)."""

    @classmethod
    def declared_outputs(cls, config: ComponentConfig) -> dict[str, tuple[int, ...]] | None:
        """Per-sample shapes of what ``extract`` gives under ``config``, computed before any
        weights are read (a metadata file beside local weights may be): ``wamkit check``
        compares them with what the targets need. Raise ``ValueError`` for a config that cannot
        give outputs; ``None`` only while a local file it needs is missing (preflight names it)."""
        return None

    @property
    def outputs(self) -> dict[str, tuple[int, ...]]:
        """What this built teacher gives (by default its :meth:`declared_outputs`)."""
        out = type(self).declared_outputs(self.config)
        if out is None:
            raise NotImplementedError(f"teacher {self.name!r}: declare its outputs in declared_outputs(config)")
        return out

    @abstractmethod
    def extract(self, frames: torch.Tensor) -> dict[str, torch.Tensor]:
        """Frames ``[B, 1+P, ch, H, W]`` (the current frame, then one per future latent frame) →
        exactly the ``outputs`` keys, each ``[B, *shape]``."""


class FieldProducer(Component):
    """Adds per-window batch fields read from the dataset, e.g. the state at the end of the action
    chunk: what a target's ``requires`` names and nothing else produces.

    Declared before any data is read, from the config alone:

    * ``columns()``: dataset keys and the frame offsets it reads, relative to the window's
      current frame (``{"observation.state": [16]}``); video and action columns are the
      window's own and cannot be requested;
    * ``fields()``: the batch keys it produces and their per-sample shapes (without B).

    ``produce(window, normalize)`` runs in the data loader on one window: ``window[key]`` is
    ``[len(offsets), ...]`` in the order of ``columns()[key]``, ``window[key + "_is_pad"]``
    ``[len(offsets)]`` marks offsets past the episode end; ``normalize(key, x)`` applies the
    dataset's normalisation of ``key`` (e.g. the state's, as ``proprio`` has). It returns exactly
    ``fields()``. ``example_window(generator)`` is a random window for the contract checks.
    """

    kind = "field_producer"

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        self.config = config
        self.ctx = ctx

    @abstractmethod
    def columns(self) -> dict[str, list[int]]:
        """Dataset keys it reads and their frame offsets from the window's current frame."""

    @abstractmethod
    def fields(self) -> dict[str, tuple[int, ...]]:
        """Batch keys it produces and their per-sample shapes (without B)."""

    def dtypes(self) -> dict[str, torch.dtype]:
        """The dtype of each field of :meth:`fields`: ``torch.bool`` for a validity mask (a key ending
        ``_valid``), ``torch.float32`` for the rest; override for others. The data loader and the
        contract suite refuse a produced field of another dtype (a float64 or int64 value would train
        silently on a converted or truncated copy)."""
        return {k: torch.bool if k.endswith("_valid") else torch.float32 for k in self.fields()}

    @abstractmethod
    def produce(self, window: Mapping[str, torch.Tensor], normalize) -> dict[str, torch.Tensor]:
        """The fields of one window (see the class docstring); exactly ``fields()``, of ``dtypes()``."""

    def example_window(self, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """Random columns: ``[len(offsets), proprio_dim]`` per key (override for other widths)."""
        g = self.ctx.geometry
        out: dict[str, torch.Tensor] = {}
        for key, offsets in self.columns().items():
            out[key] = torch.randn(len(offsets), g.proprio_dim, generator=generator)
            out[f"{key}_is_pad"] = torch.zeros(len(offsets), dtype=torch.bool)
        return out
