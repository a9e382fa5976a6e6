"""The base of every component: its pydantic ``Config``, the geometry and build context it is
built with, and the ``Component`` class (``name``, ``build``, ``contract_config``, ``preflight``).
The interfaces of each kind are :mod:`wamkit.core.interfaces`."""

from __future__ import annotations

from abc import ABC
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import torch
from pydantic import BaseModel, ConfigDict

from wamkit.core.config.dims import ModelDims


class ComponentConfig(BaseModel):
    """Base of every component config. Subclasses add ``type: Literal["<name>"]``."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


@dataclass(frozen=True)
class Geometry:
    """Token geometry of one training window, derived from data + codec config.

    Attributes:
        frame_tokens: tokens per latent frame after patchify (all cameras together).
        grid: ``(h, w)`` token grid of one latent frame.
        ref_frames: clean reference latent frames (the current observation).
        future_frames: noisy future latent frames (training only).
        action_horizon: actions per chunk Ha.
        action_dim: A.
        proprio_dim: proprio state width.
        cameras: camera views laid side by side in the frame.
        text_len: text context tokens.
        latent_channels: channels C of the latent codec.
    """

    frame_tokens: int
    grid: tuple[int, int]
    ref_frames: int = 1
    future_frames: int = 2
    action_horizon: int = 8
    action_dim: int = 4
    proprio_dim: int = 4
    cameras: int = 1
    text_len: int = 8
    latent_channels: int = 4


@dataclass(frozen=True)
class CodecGeometry:
    """What a latent codec config declares: latent ``channels`` C and its ``spatial_factor``
    s and ``temporal_factor`` tf (latents ``[B, C, 1 + (T-1)/tf, H/s, W/s]``)."""

    channels: int
    spatial_factor: int
    temporal_factor: int


@dataclass
class BuildContext:
    """What a component may read while it is built."""

    dims: ModelDims
    geometry: Geometry
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    dtype: torch.dtype = torch.float32


class Component(ABC):
    """Common surface of every registered component."""

    kind: ClassVar[str] = ""
    name: ClassVar[str] = ""
    Config: ClassVar[type[ComponentConfig]]
    size_defaults: ClassVar[dict[str, dict[str, Any]]] = {}
    """Per size profile (``model.size``), defaults of ``Config`` fields at that size; a config's
    explicit values win (e.g. a stream head of 512 × 2 blocks at ``paper``). The registry checks
    the sizes and field names."""

    @classmethod
    def build(cls, config: ComponentConfig, ctx: BuildContext) -> "Component":
        """Instantiate from a validated config. Override when construction needs more."""
        return cls(config, ctx)  # type: ignore[call-arg]

    @classmethod
    def contract_config(cls, workdir: Path) -> ComponentConfig:
        """A config the contract suite can build (default: ``cls.Config()``).

        Override when the default config cannot build, e.g. because it needs a local
        checkpoint path: write a tiny checkpoint under ``workdir`` (an empty folder owned
        by the suite, one per component) and return a config pointing at it.
        """
        return cls.Config()

    @classmethod
    def preflight(cls, config: ComponentConfig) -> list[str]:
        """Problems ``wamkit check`` can see without building: ``"field: what is wrong"`` per
        problem (e.g. a local weights path that does not exist). Default: none."""
        return []

    @classmethod
    def summary(cls) -> str:
        """First line of the class docstring."""
        return (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
