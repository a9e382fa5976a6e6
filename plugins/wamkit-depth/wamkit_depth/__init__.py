"""wamkit-depth: a future-depth target for MT-WAM's dual-stream branch.

The MT-WAM paper suggests depth as a further branch target. This plugin adds it without
touching wamkit's core:

* ``rendered-depth`` (teacher, ``inputs = "depth"``): the dataset's depth frames of one
  camera, ``[B, 1+P, 1, H, W]`` in metres (``data.depth: true``; the Meta-World demo dataset
  renders them with MuJoCo), become ``depth`` ``[B, P, G, 1]``: the mean (or median) depth
  of each cell of a ``grid`` (gh, gw) over the P future frames, optionally in log-metres.
  It has no parameters, so freezing it is trivial.
* ``future-depth`` (target): one more stream of the branch, group ``depth`` (expert
  ``"branch"``, the branch reference copy's length), with the rule
  ``depth -> ref_branch, depth``. The actions do not read it unless ``action_reads``
  (then ``action -> depth`` is added and the stream is kept in the inference cache). A
  mask-token head (:class:`wamkit.api.MaskTokenHead`) decodes the stream into
  ``[B, C, P, G, 1]``; the loss is a masked L1 (or scale-invariant log) per (sample,
  camera), masked by the frame validity ``future.valid``.
* ``mt-wam-depth`` (preset): ``mt-wam`` + ``data.depth: true`` + the teacher and the target.

The per-cell grid is the target grid of the built-in branch targets: G = gh·gw cells per
camera, row-major, matching the motion tracker's query grid.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Literal, Mapping

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator, model_validator

from wamkit.api import (
    BuildContext,
    ComponentConfig,
    StreamConfig,
    StreamTarget,
    TargetOutput,
    Teacher,
    hookimpl,
    per_pair_mean,
)

try:
    __version__ = version("wamkit-depth")
except PackageNotFoundError:  # pragma: no cover - imported from a source tree
    __version__ = "0.1.0"

__all__ = ["FutureDepth", "RenderedDepth", "cell_depth"]

PRESET = Path(__file__).with_name("mt-wam-depth.yaml")


def _positive_pair(v: tuple[int, int]) -> tuple[int, int]:
    if min(v) < 1:
        raise ValueError(f"must be two positive integers, got {tuple(v)}")
    return v


# --------------------------------------------------------------------------- teacher


def cell_depth(depth: torch.Tensor, grid: tuple[int, int], reduce: str = "mean") -> torch.Tensor:
    """Per-cell depth ``[N, gh·gw]`` (row-major) of depth maps ``[N, H, W]``.

    Cells are the bins of adaptive pooling (rows ``floor(r·H/gh)`` to ``ceil((r+1)·H/gh)``),
    so any H×W works; ``median`` is the lower median of each cell's pixels."""
    gh, gw = grid
    if reduce == "mean":
        return F.adaptive_avg_pool2d(depth[:, None], (gh, gw)).flatten(1)
    h, w = depth.shape[-2:]
    cells = []
    for r in range(gh):
        r0, r1 = (r * h) // gh, -((-(r + 1) * h) // gh)
        for c in range(gw):
            c0, c1 = (c * w) // gw, -((-(c + 1) * w) // gw)
            cells.append(depth[:, r0:r1, c0:c1].flatten(1).median(dim=1).values)
    return torch.stack(cells, dim=1)


class RenderedDepth(Teacher):
    """Per-cell metric depth of the dataset's rendered depth frames (no parameters).

    ``extract`` takes one camera's frames ``[B, 1+P, 1, H, W]`` in metres (frame 0 is the
    current frame and is not used: the target is the future) and returns ``depth``
    ``[B, P, G, 1]`` float32: per cell of ``grid``, the ``reduce`` of the depth clamped to
    ``[min_depth, max_depth]`` (non-finite pixels count as ``max_depth``); with ``log``,
    the pixels are turned into log-metres before the reduce (a geometric mean per cell).
    Several channels, if given, are averaged (a depth map has one).
    """

    name = "rendered-depth"
    inputs = "depth"

    class Config(ComponentConfig):
        type: Literal["rendered-depth"] = Field(default="rendered-depth",
                                                description="Per-cell depth of the dataset's rendered depth frames.")
        horizon: int = Field(default=2, ge=1, le=64, description=(
            "P: future frames the teacher is configured for; `outputs` declares shapes for it "
            "(extract() follows the P of its input)."))
        grid: tuple[int, int] = Field(default=(8, 8), description="(gh, gw) cells per camera; G = gh*gw, row-major.")
        reduce: Literal["mean", "median"] = Field(default="mean", description="How a cell's pixels become one depth.")
        log: bool = Field(default=False, description="Give log-metres (log of each pixel, then the reduce) "
                                                     "instead of metres; use it with `loss: silog`.")
        min_depth: float = Field(default=0.01, gt=0, description="Depth is clamped from below to this (metres).")
        max_depth: float = Field(default=10.0, gt=0, description="Depth is clamped from above to this (metres).")

        @field_validator("grid")
        @classmethod
        def _grid(cls, v: tuple[int, int]) -> tuple[int, int]:
            return _positive_pair(v)

        @model_validator(mode="after")
        def _range(self):
            if self.min_depth >= self.max_depth:
                raise ValueError(f"min_depth {self.min_depth} must be below max_depth {self.max_depth}")
            return self

    def __init__(self, config: "RenderedDepth.Config", ctx: BuildContext | None = None) -> None:
        super().__init__()
        self.config = config
        self.freeze()

    @classmethod
    def declared_outputs(cls, config: "RenderedDepth.Config") -> dict[str, tuple[int, ...]]:
        return {"depth": (config.horizon, config.grid[0] * config.grid[1], 1)}

    @torch.no_grad()
    def extract(self, frames: torch.Tensor) -> dict[str, torch.Tensor]:
        """``[B, 1+P, 1, H, W]`` metres → ``depth`` ``[B, P, gh·gw, 1]`` float32 of frames 1..P."""
        c = self.config
        where = f"teacher {self.name!r}"
        if not isinstance(frames, torch.Tensor) or frames.ndim != 5:
            shape = tuple(frames.shape) if isinstance(frames, torch.Tensor) else type(frames).__name__
            raise ValueError(f"{where}: frames must be [B, 1+P, 1, H, W] depth in metres (one camera), got {shape}")
        if frames.shape[1] < 2:
            raise ValueError(f"{where}: frames hold {frames.shape[1]} frame(s); need the current frame and at least "
                             f"one future frame ([B, 1+P, 1, H, W], P >= 1)")
        b, t, _, h, w = frames.shape
        if c.grid[0] > h or c.grid[1] > w:
            raise ValueError(f"{where}: grid {tuple(c.grid)} is finer than the {h}x{w} depth frames")
        x = frames[:, 1:].float().mean(dim=2)  # [B, P, H, W]
        x = torch.nan_to_num(x, nan=c.max_depth, posinf=c.max_depth, neginf=c.min_depth)
        x = x.clamp(c.min_depth, c.max_depth)
        if c.log:
            x = x.log()
        cells = cell_depth(x.reshape(b * (t - 1), h, w), c.grid, c.reduce)
        return {"depth": cells.reshape(b, t - 1, -1, 1)}


# --------------------------------------------------------------------------- target


class FutureDepth(StreamTarget):
    """Future per-cell depth, decoded from the branch's ``depth`` stream (masked L1 / SILog).
    The head, the stream's token group and its mask rules come from :class:`wamkit.api.StreamTarget`."""

    name = "future-depth"
    carrier = "depth"
    stream = "depth"
    requires = ("depth.targets", "future.valid")
    produces = ("depth.targets",)
    out_dim_default = 1

    class Config(StreamConfig):
        type: Literal["future-depth"] = Field(default="future-depth", description="Future per-cell depth target.")
        weight: float = Field(default=0.1, ge=0, description="λ of this loss in the total loss.")
        teacher: str = Field(default="depth", description="Name of the depth teacher under `model.teachers`.")
        loss: Literal["l1", "silog"] = Field(default="l1", description=(
            "l1: mean |prediction - target| per (sample, camera); silog: scale-invariant log loss "
            "mean(d²) - λ·mean(d)² with d = prediction - target (needs log-depth targets: teacher `log: true`)."))
        silog_lambda: float = Field(default=0.5, ge=0, le=1, description="λ of the silog loss (1: fully "
                                                                          "scale-invariant).")
        action_reads: bool = Field(default=False, description="Action queries attend to the depth stream (then it "
                                                              "is cached at inference).")

        @field_validator("grid")
        @classmethod
        def _grid(cls, v: tuple[int, int]) -> tuple[int, int]:
            return _positive_pair(v)

        @field_validator("head_dim")
        @classmethod
        def _head_dim(cls, v: int) -> int:
            if v % 4:
                raise ValueError("must be a multiple of 4 (the 2-D sine-cosine positions)")
            return v

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """``prediction``/``depth.targets`` ``[B, C, P, G, 1]``, ``future.valid`` ``[B, P]``."""
        target = batch["depth.targets"].float()
        if prediction.shape != target.shape:
            raise ValueError(f"future-depth: prediction {tuple(prediction.shape)} != targets {tuple(target.shape)}")
        d = (prediction.float() - target)[..., 0]                                   # [B, C, P, G]
        w = batch["future.valid"].float()[:, None, :, None].expand(d.shape)
        if self.config.loss == "l1":
            return TargetOutput(per_pair_mean(d.abs(), w))
        den = w.sum(dim=(2, 3)).clamp_min(1.0)
        mean = (d * w).sum(dim=(2, 3)) / den
        mean_sq = (d.pow(2) * w).sum(dim=(2, 3)) / den
        return TargetOutput((mean_sq - self.config.silog_lambda * mean.pow(2)).mean())

    def example(self, batch_size: int, generator: torch.Generator):
        g, d = self.ctx.geometry, self.ctx.dims
        hidden = torch.randn(batch_size, g.frame_tokens * g.ref_frames, d.hidden_dim,
                             generator=generator).requires_grad_(True)
        depth = 0.3 + 2.0 * torch.rand(batch_size, g.cameras, self.horizon, self.points, 1, generator=generator)
        if self.config.loss == "silog":
            depth = depth.log()
        return hidden, {"depth.targets": depth, "future.valid": torch.ones(batch_size, self.horizon, dtype=torch.bool)}

    def from_teacher(self, out: Mapping[str, torch.Tensor], spatial_factor: int) -> dict[str, torch.Tensor]:
        """Teacher outputs stacked per camera (``depth`` ``[B, C, P, G, 1]``) → batch entries.

        Depth is not a pixel quantity, so the codec's spatial factor does not enter."""
        return {"depth.targets": out["depth"].float()}

    def expected(self) -> dict[str, tuple[int, ...]]:
        """Per-sample shapes this target needs from its teacher."""
        return {"depth": (self.horizon, self.points, 1)}


# --------------------------------------------------------------------------- hooks


@hookimpl
def register_teachers(register):
    register(RenderedDepth)


@hookimpl
def register_targets(register):
    register(FutureDepth)


@hookimpl
def register_presets(register):
    register(PRESET)
