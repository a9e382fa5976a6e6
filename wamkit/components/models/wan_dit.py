"""Wan2.2-TI2V-style video DiT: the video expert of a World Action Model.

Notable features:

* Conv3d patch embedding (patch 1×2×2) of latent frames ``[B, C, T, h, w]``;
* **per-token flow time**: every token carries its group's time (clean reference copies
  t = 0), so the adaLN modulation ``t_mod`` is ``[B, L, 6, D]`` and the output head is
  modulated per token too;
* self-attention with RMSNorm on q/k over the whole attention width and **3-D RoPE**
  (head split 44/42/42 at Dh = 128) at (frame, row, col) positions — a group's frames sit
  at ``group.first_frame + i``, so MT-WAM's two reference copies get positions 0 and 1;
* text cross-attention (affine LayerNorm, no gate), GELU-tanh FFN;
* parameter names of the original Wan2.2 checkpoint (``patch_embedding``, ``blocks.N.*``,
  ``head.head``...), so a Wan2.2-TI2V-5B DiT loads strictly by name.

Sizes come from ``model.dims`` (cpu default: hidden 128, 6 layers; paper: 3072, 30 layers,
24 × 128 heads, FFN 14336) and the codec's latent channels (48 for the Wan2.2 VAE).
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Literal, Optional

import torch
from pydantic import Field, field_validator
from torch import nn

from wamkit.core.config.paths import LocalPath
from wamkit.components.models.layers import (LayerNorm32, RopeTables, WanBlock, embed_time, rope_3d, text_mlp,
                                             time_mlps, wan_init)
from wamkit.core.interfaces import Backbone, BuildContext, ComponentConfig, ExpertState
from wamkit.core.tokens import TokenGroup
from wamkit.core.weights import load_strict


class WanHead(nn.Module):
    """Output head: float32 LayerNorm, per-token (shift, scale) modulation, Linear."""

    def __init__(self, dim: int, out_dim: int, patch: tuple[int, int, int], eps: float) -> None:
        super().__init__()
        self.norm = LayerNorm32(dim, eps)
        self.head = nn.Linear(dim, out_dim * patch[0] * patch[1] * patch[2])
        self.modulation = nn.Parameter(torch.randn(1, 2, dim) / dim**0.5)

    def forward(self, x: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        """``x``, ``e`` ``[B, L, D]`` → ``[B, L, C·prod(patch)]``."""
        shift, scale = (self.modulation.unsqueeze(0) + e.unsqueeze(2)).chunk(2, dim=2)
        return self.head(self.norm(x) * (1 + scale.squeeze(2)) + shift.squeeze(2))


class WanVideoDiT(Backbone):
    """Wan2.2-style video diffusion transformer (video expert)."""

    name = "wan22-dit"
    patch = (1, 2, 2)

    class Config(ComponentConfig):
        type: Literal["wan22-dit"] = Field(default="wan22-dit", description="Wan2.2-TI2V-style video DiT.")
        eps: float = Field(default=1e-6, gt=0, description="Epsilon of every norm.")
        rope_theta: float = Field(default=10000.0, gt=0, description="RoPE base θ.")
        init: Literal["wan", "random"] = Field(
            default="wan", description="'wan': Xavier init of linears, N(0, 0.02) embeddings, zero output head; "
                                       "'random': PyTorch defaults (for tests).")
        checkpoint: Optional[LocalPath] = Field(
            default=None, description="Local path of a Wan2.2 DiT checkpoint (a .safetensors file or a folder of "
                                      "shards) in the original key layout, loaded strictly after init.")
        patch: tuple[Literal[1], int, int] = Field(default=(1, 2, 2), description=(
            "Patch (frames, rows, cols) of the patch embedding; one token per patch (Wan2.2: 1x2x2). Frames "
            "must be 1: reference and future latent frames are separate token groups."))

        @field_validator("patch")
        @classmethod
        def _positive(cls, v):
            if min(v) < 1:
                raise ValueError(f"patch sizes must be >= 1, got {tuple(v)}")
            return v

    @classmethod
    def preflight(cls, config: Config) -> list[str]:
        from pathlib import Path

        if config.checkpoint and not Path(config.checkpoint).expanduser().exists():
            return [f"checkpoint: {config.checkpoint!r} does not exist"]
        return []

    @classmethod
    def pretrained_prediction(cls, config: Config) -> str | None:
        return "velocity" if config.checkpoint else None

    @classmethod
    def patch_of(cls, config: Config) -> tuple[int, int, int]:
        return tuple(config.patch)

    def tail_blocks(self, start: int) -> list[nn.Module]:
        return [copy.deepcopy(self.blocks[i]) for i in range(start, self.num_layers)]

    def token_conditioning(self, state: ExpertState, span: slice, repeat: int = 1) -> dict[str, Any]:
        """``t_mod`` ``[B, k·L, 6, D]`` and ``freqs`` (the rotary table, ``[k·L, ...]``) of the span."""
        t_mod, freqs = state.extras["t_mod"][:, span], state.extras["freqs"][span]
        return {"t_mod": t_mod.repeat(1, repeat, 1, 1), "freqs": freqs.repeat(repeat, *(1,) * (freqs.ndim - 1))}

    def load_pretrained(self) -> None:
        """A Wan2.2 DiT checkpoint (its original key layout) at ``config.checkpoint``, strictly."""
        if self.config.checkpoint:
            load_strict(self, Path(self.config.checkpoint).expanduser())

    def __init__(self, config: Config, ctx: BuildContext) -> None:
        super().__init__()
        self.rope = RopeTables()  # per geometry, built on first use
        d, g = ctx.dims, ctx.geometry
        self.config = config
        self.dim, self.freq_dim = d.hidden_dim, d.freq_dim
        self.num_layers, self.num_heads, self.head_dim = d.num_layers, d.num_heads, d.head_dim
        self.channels = g.latent_channels
        self.patch = tuple(config.patch)
        self.patch_embedding = nn.Conv3d(self.channels, d.hidden_dim, kernel_size=self.patch, stride=self.patch)
        self.text_embedding = text_mlp(d.text_dim, d.hidden_dim)
        self.time_embedding, self.time_projection = time_mlps(d.freq_dim, d.hidden_dim)
        self.blocks = nn.ModuleList(
            WanBlock(d.hidden_dim, d.num_heads, d.head_dim, d.ffn_dim, config.eps) for _ in range(d.num_layers))
        self.head = WanHead(d.hidden_dim, self.channels, self.patch, config.eps)
        if config.init == "wan":
            self.init_weights()

    def init_weights(self) -> None:
        """Wan's init: Xavier-uniform linears (zero bias), N(0, 0.02) text/time MLPs, zero head."""
        wan_init(self, (self.text_embedding, self.time_embedding))
        nn.init.xavier_uniform_(self.patch_embedding.weight.flatten(1))
        nn.init.zeros_(self.head.head.weight)

    # ---------------------------------------------------------------- input
    def embed(self, inputs: list[tuple[TokenGroup, torch.Tensor, torch.Tensor]],
              context: torch.Tensor) -> ExpertState:
        tokens, mods, embs, freqs, grids = [], [], [], [], []
        dtype = self.patch_embedding.weight.dtype
        for group, latents, t in inputs:
            if latents.ndim != 5 or latents.shape[1] != self.channels:
                raise ValueError(f"{self.name}: group {group.name!r} latents must be [B, {self.channels}, T, h, w], "
                                 f"got {tuple(latents.shape)}")
            x = self.patch_embedding(latents.to(dtype))                       # [B, D, T, gh, gw]
            b, _, f, gh, gw = x.shape
            if group.length != f * gh * gw:
                raise ValueError(f"{self.name}: group {group.name!r} declares {group.length} tokens, "
                                 f"latents give {f}x{gh}x{gw} = {f * gh * gw}")
            tokens.append(x.flatten(2).transpose(1, 2))                       # [B, f*gh*gw, D]
            e, t_mod = embed_time(self.time_embedding, self.time_projection, self.freq_dim, t.expand(b))
            n = f * gh * gw
            embs.append(e[:, None].expand(b, n, self.dim))
            mods.append(t_mod[:, None].expand(b, n, 6, self.dim))
            freqs.append((group.first_frame, f, gh, gw))
            grids.append((f, gh, gw))
        return ExpertState(
            x=torch.cat(tokens, 1), groups=tuple(g.name for g, _, _ in inputs),
            lengths=tuple(g.length for g, _, _ in inputs),
            extras={"t_mod": torch.cat(mods, 1), "e": torch.cat(embs, 1),
                    "freqs": self.rope.get(tuple(freqs), tokens[0].device, lambda: self._rope(freqs)), "grids": grids,
                    "context": self.text_embedding(context.to(dtype))},
        )

    def _rope(self, grids: list[tuple[int, int, int, int]]) -> torch.Tensor:
        """3-D rotary table ``[L, Dh/2]`` of token groups given as (first frame, f, gh, gw)."""
        out = []
        for first, f, gh, gw in grids:
            fi, ri, ci = torch.meshgrid(torch.arange(f) + first, torch.arange(gh), torch.arange(gw), indexing="ij")
            out.append(rope_3d(fi.flatten(), ri.flatten(), ci.flatten(), self.head_dim, self.config.rope_theta))
        return torch.cat(out, 0)

    # ---------------------------------------------------------------- joint attention halves
    def attn_qkv(self, layer: int, state: ExpertState):
        q, k, v, pending = self.blocks[layer]("pre", state.x, state.extras["t_mod"], state.extras["freqs"])
        state.extras["pending"] = pending
        return q, k, v

    def attn_post(self, layer: int, state: ExpertState, attn_out: torch.Tensor) -> ExpertState:
        state.x = self.blocks[layer]("post", attn_out, state.extras.pop("pending"), state.extras["context"])
        return state

    # ---------------------------------------------------------------- output
    def head_tokens(self, state: ExpertState, group: str) -> torch.Tensor:
        """Head output ``[B, Lg, C·prod(patch)]`` of one group's tokens."""
        span = state.span(group)
        return self.head(state.x[:, span], state.extras["e"][:, span])

    def unpatchify(self, tokens: torch.Tensor, grid: tuple[int, int, int]) -> torch.Tensor:
        """``[B, f·gh·gw, C·pt·ph·pw]`` → ``[B, C, f·pt, gh·ph, gw·pw]``."""
        b = tokens.shape[0]
        f, gh, gw = grid
        pt, ph, pw = self.patch
        u = tokens.reshape(b, f, gh, gw, pt, ph, pw, self.channels)
        u = torch.einsum("bfhwpqrc->bcfphqwr", u)
        return u.reshape(b, self.channels, f * pt, gh * ph, gw * pw)

    def predict(self, state: ExpertState, group: str) -> torch.Tensor:
        """Velocity ``[B, C, Tg, h, w]`` of ``group``."""
        grid = state.extras["grids"][state.groups.index(group)]
        return self.unpatchify(self.head_tokens(state, group), grid)
