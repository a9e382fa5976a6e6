"""Mask-token decoder heads for branch streams (training only).

Per camera: the stream's final hidden states of that camera's token block are projected
(no positional embedding), concatenated with P·G query tokens — one learned mask token +
a fixed 2-D sine–cosine position over the target grid + a learned future-frame embedding —
run through a shallow pre-norm transformer, and the query positions are mapped by a final
LayerNorm + Linear to the target width (2 for displacements, d_ψ for features).

    hidden [B, L, D] (L = C cameras side by side) → prediction [B, C, P, G, out]
"""

from __future__ import annotations

import torch
from torch import nn


def sincos_2d(gh: int, gw: int, dim: int) -> torch.Tensor:
    """Fixed 2-D sine–cosine positions ``[gh·gw, dim]`` (half the width per axis)."""
    if dim % 4:
        raise ValueError(f"sin-cos position width must be a multiple of 4, got {dim}")
    quarter = dim // 4
    omega = 1.0 / 10000 ** (torch.arange(quarter, dtype=torch.float64) / quarter)
    ys, xs = torch.meshgrid(torch.arange(gh, dtype=torch.float64), torch.arange(gw, dtype=torch.float64), indexing="ij")
    out = [f(pos.flatten()[:, None] * omega[None]) for pos in (ys, xs) for f in (torch.sin, torch.cos)]
    return torch.cat(out, dim=1).float()


class MaskTokenHead(nn.Module):
    """Decode one stream into per-camera, per-future-frame grid predictions."""

    def __init__(self, in_dim: int, out_dim: int, horizon: int, grid: tuple[int, int], cameras: int,
                 token_grid: tuple[int, int], dim: int = 64, depth: int = 2, heads: int = 4) -> None:
        super().__init__()
        self.horizon, self.grid, self.cameras, self.token_grid = horizon, tuple(grid), cameras, tuple(token_grid)
        if token_grid[1] % cameras:
            raise ValueError(f"token grid {token_grid} does not split into {cameras} equal camera column blocks")
        self.obs_proj = nn.Linear(in_dim, dim)
        self.mask_token = nn.Parameter(torch.randn(1, 1, dim) * 0.02)
        self.frame_emb = nn.Parameter(torch.randn(horizon, 1, dim) * 0.02)
        self.register_buffer("pos", sincos_2d(grid[0], grid[1], dim), persistent=False)
        layer = nn.TransformerEncoderLayer(dim, heads, dim_feedforward=4 * dim, dropout=0.0, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.decoder = nn.TransformerEncoder(layer, depth, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(dim)
        self.pred = nn.Linear(dim, out_dim)

    def split_cameras(self, hidden: torch.Tensor) -> torch.Tensor:
        """``[B, gh·gw_all, D]`` → ``[B·C, gh·gw_cam, D]`` (cameras are column blocks)."""
        b, _, d = hidden.shape
        gh, gw = self.token_grid
        x = hidden.reshape(b, gh, self.cameras, gw // self.cameras, d).permute(0, 2, 1, 3, 4)
        return x.reshape(b * self.cameras, gh * (gw // self.cameras), d)

    def forward(self, hidden: torch.Tensor) -> torch.Tensor:
        b = hidden.shape[0]
        obs = self.obs_proj(self.split_cameras(hidden))                       # [B·C, n_obs, dim]
        g = self.grid[0] * self.grid[1]
        queries = (self.mask_token + self.pos[None] + self.frame_emb).reshape(1, self.horizon * g, -1)
        seq = torch.cat([obs, queries.expand(obs.shape[0], -1, -1)], dim=1)
        out = self.pred(self.norm(self.decoder(seq)[:, obs.shape[1]:]))       # [B·C, P·G, out]
        return out.reshape(b, self.cameras, self.horizon, g, -1)


def per_pair_mean(values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``Σ w·v / max(1, Σ w)`` over (P, G) for each (sample, camera), then the mean over B·C.

    ``values``/``weights``: ``[B, C, P, G]``."""
    num = (values * weights).sum(dim=(2, 3))
    den = weights.sum(dim=(2, 3)).clamp_min(1.0)
    return (num / den).mean()


