"""CoTracker3 (offline), the paper's point tracker, as the ``cotracker3`` motion teacher; the
network is :mod:`wamkit.components.teachers.cotracker_net`.

The official offline predictor resizes the video to ``model_resolution`` (384×512, bilinear,
``align_corners=True``), maps query pixels by (size_model − 1)/(size_input − 1) and the tracks
back, and — in the CoTracker3 release (commit 5dd71b0 of facebookresearch/co-tracker) — calls
a point visible when σ(vis) > 0.9, while its online predictor uses σ(vis)·σ(conf) > 0.6.
This teacher defaults to the latter (``use_confidence``, ``visibility_threshold``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator, model_validator

from wamkit.core.config.paths import LocalPath
from wamkit.components.teachers.classic import _HORIZON, check_frames, grid_points
from wamkit.components.teachers.cotracker_net import (CoTracker3Dims, CoTracker3Offline, checkpoint_problem,
                                                      load_cotracker3, points_on_grid)
from wamkit.core.interfaces import BuildContext, ComponentConfig, Teacher
from wamkit.core.weights import CheckpointError

# --------------------------------------------------------------------------- the teacher

DIM_FIELDS = ("latent_dim", "hidden_size", "num_heads", "depth", "virtual_tracks", "corr_hidden", "corr_dim",
              "window_len")
"""Config fields that size the network (the rest of :class:`CoTracker3Dims` is fixed)."""


class CoTracker3Teacher(Teacher):
    """CoTracker3 offline point tracker from a local checkpoint (the paper's motion teacher).

    Output contract as ``lk-tracker`` (:mod:`wamkit.components.teachers.classic`): ``tracks`` ``[P, G, 2]``
    displacements from f0 and ``visible`` ``[P, G]`` for the gh×gw ``grid`` of query points at
    the cell centres of f0 (:func:`~wamkit.components.teachers.classic.grid_points`, row-major), in pixels of the
    **input frames** (so camera pixels, what the motion target divides by γ). Inside, all
    1+P frames are resized to ``model_resolution`` (bilinear, ``align_corners=True``), the
    queries mapped by (size_model − 1)/(size_in − 1), a ``support_grid``² grid of extra points
    tracked along (not returned), as the official predictor, and the tracks mapped back.
    ``visible``: σ(vis)·σ(conf) > ``visibility_threshold`` (σ(vis) alone with
    ``use_confidence: false``), and the point inside fk. A non-finite track (a guard, so the
    output is always finite as ``lk-tracker``'s) is returned as 0 and invisible. Float32,
    deterministic.
    """

    name = "cotracker3"

    class Config(ComponentConfig):
        type: Literal["cotracker3"] = Field(default="cotracker3", description="CoTracker3 offline point tracker.")
        checkpoint: LocalPath = Field(description=(
            "Local CoTracker3 offline checkpoint: the official scaled_offline.pth (facebook/cotracker3; a torch "
            "state dict, also nested under 'model') or a .safetensors file with the same keys. Never downloaded."))
        horizon: int = Field(default=2, ge=1, le=64, description=_HORIZON)
        grid: tuple[int, int] = Field(default=(8, 8), description=(
            "(gh, gw) query points at the cell centres of f0 (of the input frames); G = gh*gw."))
        model_resolution: tuple[int, int] = Field(default=(384, 512), description=(
            "(height, width) the frames are resized to for the network (multiples of 4, at least 32); the "
            "official 384x512. Tracks are mapped back to input pixels."))
        iterations: int = Field(default=6, ge=1, le=64, description="Refinement iterations (the official predictor's 6).")
        support_grid: int = Field(default=6, ge=0, le=32, description=(
            "Also track an s x s grid of points over the frame (not returned), as the official predictor does "
            "for given queries (6); 0: none."))
        visibility_threshold: float = Field(default=0.6, gt=0, lt=1, description=(
            "A point is visible where the (product of) probabilities exceeds this."))
        use_confidence: bool = Field(default=True, description=(
            "Visibility is sigmoid(vis)*sigmoid(conf) (official online predictor, threshold 0.6); false: "
            "sigmoid(vis) alone (the release's offline predictor, threshold 0.9)."))
        latent_dim: int = Field(default=128, gt=0, description="Feature channels of the CNN (multiple of 4); 128 official.")
        hidden_size: int = Field(default=384, gt=0, description="Width of the update transformer; 384 official.")
        num_heads: int = Field(default=8, gt=0, description="Attention heads (divide hidden_size); 8 official.")
        depth: int = Field(default=3, gt=0, description="Time/space attention rounds of the update transformer; 3 official.")
        virtual_tracks: int = Field(default=64, gt=0, description="Learned virtual-track tokens; 64 official.")
        corr_hidden: int = Field(default=384, gt=0, description="Hidden width of the correlation MLP; 384 official.")
        corr_dim: int = Field(default=256, gt=0, description="Correlation embedding per pyramid level; 256 official.")
        window_len: int = Field(default=60, gt=0, description=(
            "Frames of the stored time embedding (resampled to 1+P); 60 for scaled_offline.pth."))

        @field_validator("grid")
        @classmethod
        def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
            if min(v) < 1:
                raise ValueError(f"must be two positive integers, got {v}")
            return v

        @field_validator("model_resolution")
        @classmethod
        def _resolution(cls, v: tuple[int, int]) -> tuple[int, int]:
            if min(v) < 32 or v[0] % 4 or v[1] % 4:
                raise ValueError(f"must be multiples of 4 (the stride), at least 32, got {v}")
            return v

        @model_validator(mode="after")
        def _dims(self):
            if self.latent_dim % 4:
                raise ValueError(f"latent_dim must be a multiple of 4, got {self.latent_dim}")
            if self.hidden_size % self.num_heads:
                raise ValueError(f"num_heads ({self.num_heads}) must divide hidden_size ({self.hidden_size})")
            return self

    @classmethod
    def preflight(cls, config) -> list[str]:
        from wamkit.core.io import missing_path

        return missing_path("checkpoint", config.checkpoint, folder=False)

    def __init__(self, config: "CoTracker3Teacher.Config", ctx: BuildContext | None = None) -> None:
        super().__init__()
        self.config = config
        path = Path(config.checkpoint).expanduser()
        what = checkpoint_problem(path)
        if what:
            raise FileNotFoundError(
                f"teacher 'cotracker3': `checkpoint` {str(path)!r} {what}; set it to a local CoTracker3 offline "
                f"checkpoint file (scaled_offline.pth from facebook/cotracker3, or a .safetensors file with its keys)")
        self.dims = CoTracker3Dims(**{f: getattr(config, f) for f in DIM_FIELDS})
        self.model = CoTracker3Offline(self.dims)
        try:
            load_cotracker3(self.model, path)
        except CheckpointError as exc:
            raise CheckpointError(f"teacher 'cotracker3': {exc}\n  (the teacher's size fields must match the "
                                  f"checkpoint; the defaults are those of scaled_offline.pth)") from None
        if ctx is not None:
            self.to(ctx.device)
        self.freeze()

    @classmethod
    def declared_outputs(cls, config: "CoTracker3Teacher.Config") -> dict[str, tuple[int, ...]]:
        p, g = config.horizon, config.grid[0] * config.grid[1]
        return {"tracks": (p, g, 2), "visible": (p, g)}

    @torch.no_grad()
    def extract(self, frames: torch.Tensor) -> dict[str, torch.Tensor]:
        """``[B, 1+P, 3, H, W]`` in [0, 1] → ``tracks`` ``[B, P, G, 2]`` float32 (input pixels),
        ``visible`` ``[B, P, G]`` bool."""
        check_frames(self, frames)
        c = self.config
        b, t, _, h, w = frames.shape
        if c.grid[0] > h or c.grid[1] > w:
            raise ValueError(f"teacher 'cotracker3': `grid` {tuple(c.grid)} is finer than the frames ({h}x{w})")
        dev = self.model.time_emb.device
        mh, mw = c.model_resolution
        video = frames.reshape(b * t, 3, h, w).to(dev, torch.float32)
        if (h, w) != (mh, mw):
            video = F.interpolate(video, size=(mh, mw), mode="bilinear", align_corners=True)
        to_model = torch.tensor([(mw - 1) / max(w - 1, 1), (mh - 1) / max(h - 1, 1)], device=dev)
        pts = torch.from_numpy(grid_points(c.grid, (h, w))).to(dev)  # [G, 2]
        queries = pts * to_model
        if c.support_grid:
            queries = torch.cat([queries, points_on_grid(c.support_grid, (mh, mw)).to(dev)])
        coords, vis, conf = self.model(video.reshape(b, t, 3, mh, mw), queries.expand(b, -1, -1), c.iterations)
        g = len(pts)
        pos = coords[:, 1:, :g] / to_model  # [B, P, G, 2] input pixels
        prob = vis[:, 1:, :g] * conf[:, 1:, :g] if c.use_confidence else vis[:, 1:, :g]
        inside = (pos[..., 0] >= 0) & (pos[..., 0] <= w - 1) & (pos[..., 1] >= 0) & (pos[..., 1] <= h - 1)
        tracks = pos - pts
        finite = torch.isfinite(tracks).all(-1)
        tracks = torch.where(finite[..., None], tracks, torch.zeros_like(tracks))
        visible = (prob > c.visibility_threshold) & inside & finite
        return {"tracks": tracks.float().to(frames.device), "visible": visible.to(frames.device)}

    @classmethod
    def contract_config(cls, workdir: Path) -> "CoTracker3Teacher.Config":
        """A tiny random CoTracker3 checkpoint written under ``workdir`` (for the contract suite)."""
        from wamkit.components.tiny_checkpoints import TINY_COTRACKER3, write_tiny_cotracker3

        path = write_tiny_cotracker3(Path(workdir) / "cotracker3.pth")
        return cls.Config(checkpoint=str(path), model_resolution=(32, 32), iterations=2, support_grid=2,
                          **TINY_COTRACKER3)

