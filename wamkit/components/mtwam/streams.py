"""MT-WAM's built-in branch and its two targets (paper, Method; method-notes A.4, D).

* ``dual-stream`` branch (:mod:`wamkit.components.mtwam.branch`);
* ``motion``: future 2-D point displacements from a frozen tracker, divided by the codec's
  spatial factor γ; weight = visibility × frame validity; ½‖·‖² normalised per
  (sample, camera); its stream is read by the actions (``action_reads``) and so kept in
  the inference cache (the motion KV cache);
* ``visual-features``: frozen feature-teacher patch targets of the P future frames, loss
  1 − cos per (sample, camera); its stream is not read by the actions (not computed at
  inference) unless ``action_reads`` (the ablation).

Each target adds one stream group ``[motion|feature]`` of the branch reference copy's
length, active from the fork layer, with rules ``<stream> -> ref_branch, <stream>``.
"""

from __future__ import annotations

from typing import Literal, Mapping

import torch
import torch.nn.functional as F
from pydantic import Field

from wamkit.components.mtwam.branch import DualStreamBranch
from wamkit.components.mtwam.heads import MaskTokenHead, per_pair_mean
from wamkit.core.config.dims import ModelDims
from wamkit.core.hookspecs import hookimpl
from wamkit.core.interfaces import BuildContext, ComponentConfig, Geometry, PredictionTarget, TargetOutput, TaughtTargetConfig
from wamkit.core.tokens import TokenGroup


class StreamConfig(TaughtTargetConfig):
    """Fields every stream target has: λ, its teacher, the target grid, whether actions read the
    stream, and the mask-token head's size."""

    weight: float = Field(default=0.5, ge=0, description="λ of this loss in the total loss.")
    grid: tuple[int, int] = Field(default=(8, 8), description="Target grid (gh, gw) per camera; must match the teacher's.")
    action_reads: bool = Field(default=False, description="Action queries attend to this stream (then it is cached "
                                                          "at inference).")
    head_dim: int = Field(default=64, gt=0, description="Width of the mask-token decoder.")
    head_depth: int = Field(default=2, gt=0, description="Transformer layers of the mask-token decoder.")
    head_heads: int = Field(default=4, gt=0, description="Attention heads of the mask-token decoder.")


class StreamTarget(PredictionTarget):
    """A target decoded from one branch stream by a mask-token head: the base of every MT-WAM
    stream target (motion, visual features, a plugin's depth...).

    A subclass sets ``name``, ``carrier`` (its TokenGroup's name in the layout, and the
    ``stream``), ``requires`` (batch fields), ``out_dim_default`` (values per point, or
    overrides :meth:`out_dim`), its ``Config`` (a :class:`StreamConfig`), and implements
    ``loss``, ``example``, ``from_teacher`` and ``expected``. At the ``paper`` size its head is
    512 wide, 2 blocks, 16 heads (:attr:`size_defaults`). The base gives the head
    (``[B, C, P, G, out_dim]`` from the stream's hidden states), the stream's token group (the
    branch reference copy's length; kept at inference only when ``action_reads``) and its mask
    rules (the stream reads ``ref_branch`` and itself; the actions read it when ``action_reads``).
    """

    size_defaults = {"paper": {"head_dim": 512, "head_depth": 2, "head_heads": 16}}

    stream: str = ""
    out_dim_default: int = 2

    def __init__(self, config: ComponentConfig, ctx: BuildContext) -> None:
        super().__init__(config, ctx)
        g = ctx.geometry
        self.horizon = max(1, g.future_frames)
        self._head = MaskTokenHead(ctx.dims.hidden_dim, self.out_dim(), self.horizon, config.grid, g.cameras,
                                   g.grid, config.head_dim, config.head_depth, config.head_heads)

    def out_dim(self) -> int:
        return self.out_dim_default

    def head(self):
        return self._head

    def groups(self, geom: Geometry, dims: ModelDims) -> list[TokenGroup]:
        """One stream of the branch reference copy's length (the assembly sets its layer
        span from ``model.branch``)."""
        n = geom.frame_tokens * geom.ref_frames
        return [TokenGroup(self.stream, "branch", n, frame_size=geom.frame_tokens, first_frame=0, source="stream",
                           inference=self.config.action_reads)]

    def rules(self) -> tuple[str, ...]:
        own = (f"{self.stream} -> ref_branch, {self.stream}",)
        return own + ((f"action -> {self.stream}",) if self.config.action_reads else ())

    @property
    def points(self) -> int:
        return self.config.grid[0] * self.config.grid[1]

    def shape_hint(self) -> str:
        return f" (horizon = {self.horizon} future latent frame(s), grid {tuple(self.config.grid)})"


class MotionTarget(StreamTarget):
    """Future 2-D point trajectories (cumulative displacement from the current frame, / γ)."""

    name = "motion"
    carrier = "motion"
    stream = "motion"
    requires = ("motion.tracks", "motion.visible", "future.valid")
    produces = ("motion.tracks", "motion.visible")

    class Config(StreamConfig):
        type: Literal["motion"] = Field(default="motion", description="Future point-trajectory target.")
        teacher: str = Field(default="tracker", description="Name of the tracker under `model.teachers`.")
        action_reads: bool = Field(default=True, description="Action queries attend to the motion stream (the motion "
                                                             "KV cache at inference).")
        use_visibility: bool = Field(default=True, description="Weight points by the tracker's visibility.")

    def expected(self) -> dict[str, tuple[int, ...]]:
        return {"tracks": (self.horizon, self.points, 2), "visible": (self.horizon, self.points)}

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """``prediction``/``motion.tracks`` ``[B, C, P, G, 2]``, ``motion.visible`` ``[B, C, P, G]``,
        ``future.valid`` ``[B, P]``."""
        tracks = batch["motion.tracks"].float()
        if prediction.shape != tracks.shape:
            raise ValueError(f"motion: prediction {tuple(prediction.shape)} != tracks {tuple(tracks.shape)}")
        w = batch["future.valid"].float()[:, None, :, None].expand(tracks.shape[:-1])
        if self.config.use_visibility:
            w = w * batch["motion.visible"].float()
        err = 0.5 * (prediction.float() - tracks).pow(2).sum(-1)
        return TargetOutput(per_pair_mean(err, w), {"visible": float(batch["motion.visible"].float().mean())})

    def example(self, batch_size: int, generator: torch.Generator):
        g, d = self.ctx.geometry, self.ctx.dims
        hidden = torch.randn(batch_size, g.frame_tokens, d.hidden_dim, generator=generator).requires_grad_(True)
        shape = (batch_size, g.cameras, self.horizon, self.points)
        return hidden, {"motion.tracks": torch.randn(*shape, 2, generator=generator),
                        "motion.visible": torch.rand(shape, generator=generator) > 0.2,
                        "future.valid": torch.ones(batch_size, self.horizon, dtype=torch.bool)}

    def from_teacher(self, out: Mapping[str, torch.Tensor], spatial_factor: int) -> dict[str, torch.Tensor]:
        """Teacher outputs stacked per camera (``tracks`` ``[B, C, P, G, 2]`` in pixels) → batch entries."""
        return {"motion.tracks": out["tracks"].float() / spatial_factor, "motion.visible": out["visible"].bool()}


class VisualFeatureTarget(StreamTarget):
    """Future visual-feature patch targets from a frozen feature teacher (cosine loss)."""

    name = "visual-features"
    carrier = "feature"
    stream = "feature"
    requires = ("feature.targets", "future.valid")
    produces = ("feature.targets",)

    class Config(StreamConfig):
        type: Literal["visual-features"] = Field(default="visual-features", description="Future visual-feature target.")
        weight: float = Field(default=0.25, ge=0, description="λ of this loss in the total loss.")
        teacher: str = Field(default="features", description="Name of the feature teacher under `model.teachers`.")
        dim: int = Field(default=32, gt=0, description="Feature width d_ψ; must match the teacher's.")

    def out_dim(self) -> int:
        return self.config.dim

    def expected(self) -> dict[str, tuple[int, ...]]:
        return {"features": (self.horizon, self.points, self.config.dim)}

    def loss(self, prediction: torch.Tensor, batch: Mapping[str, torch.Tensor]) -> TargetOutput:
        """``prediction``/``feature.targets`` ``[B, C, P, G, d]``, ``future.valid`` ``[B, P]``."""
        target = batch["feature.targets"].float()
        if prediction.shape != target.shape:
            raise ValueError(f"visual-features: prediction {tuple(prediction.shape)} != targets {tuple(target.shape)}")
        dist = 1 - F.cosine_similarity(prediction.float(), target, dim=-1, eps=1e-6)
        w = batch["future.valid"].float()[:, None, :, None].expand(dist.shape)
        return TargetOutput(per_pair_mean(dist, w))

    def example(self, batch_size: int, generator: torch.Generator):
        g, d = self.ctx.geometry, self.ctx.dims
        hidden = torch.randn(batch_size, g.frame_tokens, d.hidden_dim, generator=generator).requires_grad_(True)
        return hidden, {"feature.targets": torch.randn(batch_size, g.cameras, self.horizon, self.points,
                                                       self.config.dim, generator=generator),
                        "future.valid": torch.ones(batch_size, self.horizon, dtype=torch.bool)}

    def from_teacher(self, out: Mapping[str, torch.Tensor], spatial_factor: int) -> dict[str, torch.Tensor]:
        return {"feature.targets": out["features"].float()}


@hookimpl
def register_branches(register):
    register(DualStreamBranch)


@hookimpl
def register_targets(register):
    register(MotionTarget)
    register(VisualFeatureTarget)
