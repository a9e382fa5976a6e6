"""MT-WAM's dual-stream dynamic branch.

Notable features:

* equal-width **copies of the backbone's last M blocks** (hot start, updated independently),
  entered at layer N − M from the hidden states of the branch reference copy
  (``source_group``, MT-WAM's ``ref_branch``);
* one **stream** per target that declares a group carried by ``"branch"`` (motion,
  feature, a plugin's depth...): each starts from the same reference hidden states plus
  its own learnable stream embedding, and shares the reference copy's time modulation and
  RoPE positions;
* **stream-specific FFNs**: every copied block's FFN is duplicated per stream and each
  stream always uses its own; attention projections, norms and modulation are shared;
* no text cross-attention (the reference's ``read_text=False``); streams never see each
  other unless a mask rule says so.
"""

from __future__ import annotations

import copy
from typing import Literal, Optional

import torch
from pydantic import Field
from torch import nn

from wamkit.core.interfaces import Backbone, Branch, BuildContext, ComponentConfig, ExpertState


class StreamFFN(nn.Module):
    """Per-stream copies of one block's FFN; ``forward(x, spans)`` routes token spans."""

    def __init__(self, ffn: nn.Module, streams: tuple[str, ...]) -> None:
        super().__init__()
        self.experts = nn.ModuleDict({s: copy.deepcopy(ffn) for s in streams})

    def forward(self, x: torch.Tensor, spans: dict[str, slice]) -> torch.Tensor:
        return torch.cat([self.experts[s](x[:, sl]) for s, sl in spans.items()], dim=1)


class DualStreamBranch(Branch):
    """Copied tail of the video expert carrying the branch streams (MT-WAM)."""

    name = "dual-stream"

    class Config(ComponentConfig):
        type: Literal["dual-stream"] = Field(default="dual-stream", description="MT-WAM dual-stream dynamic branch.")
        depth: Optional[int] = Field(
            default=None, ge=1, description="M, the number of copied final blocks; null: round(fraction · N).")
        fraction: float = Field(default=1 / 3, gt=0, le=1, description=(
            "M as a fraction of the backbone depth when `depth` is null (1/3: 10 of 30 blocks at paper size, "
            "2 of 6 at the CPU default)."))
        source_group: str = Field(default="ref_branch", description="Video group whose hidden states enter the branch.")
        embed_std: float = Field(default=0.02, ge=0, description="Init std of the stream embeddings (stream i also "
                                                                 "gets +0.02·i so they differ, as the reference).")

    @classmethod
    def layer_span(cls, config: Config, num_layers: int) -> tuple[int, int]:
        """Layers ``(N − M, N)`` in which the branch's streams exist."""
        depth = config.depth or max(1, round(config.fraction * num_layers))
        if depth > num_layers:
            raise ValueError(f"model.branch.depth={depth} exceeds the backbone's {num_layers} layers")
        return num_layers - depth, num_layers

    def __init__(self, config: Config, ctx: BuildContext) -> None:
        super().__init__()
        d = ctx.dims
        self.config = config
        self.num_layers, self.num_heads, self.head_dim = d.num_layers, d.num_heads, d.head_dim
        self.depth = d.num_layers - self.layer_span(config, d.num_layers)[0]
        self.fork_layer = d.num_layers - self.depth
        self.source_group = config.source_group
        self.dim = d.hidden_dim
        self.blocks = nn.ModuleList()
        self.stream_embeddings = nn.ParameterDict()
        self.streams: tuple[str, ...] = ()

    def init_from(self, backbone: Backbone, streams: tuple[str, ...] = ()) -> None:
        """Copy blocks N−M..N−1 of ``backbone``; one FFN copy and embedding per stream.

        Runs under ``torch.random.fork_rng`` so the global RNG is left as it was."""
        if not streams:
            raise ValueError("a branch needs at least one stream (a target whose group is carried by 'branch')")
        if backbone.num_layers != self.num_layers or backbone.dim != self.dim:
            raise ValueError(f"branch geometry ({self.num_layers} layers, width {self.dim}) does not match the "
                             f"backbone ({backbone.num_layers}, {backbone.dim})")
        self.streams = tuple(streams)
        blocks = []
        for block in backbone.tail_blocks(self.fork_layer):
            block.has_cross = False
            if hasattr(block, "cross_attn"):
                del block.cross_attn, block.norm3
            block.ffn = StreamFFN(block.ffn, self.streams)
            blocks.append(block)
        self.blocks = nn.ModuleList(blocks)
        with torch.random.fork_rng():
            torch.manual_seed(0)
            for i, s in enumerate(self.streams):
                self.stream_embeddings[s] = nn.Parameter(torch.randn(self.dim) * self.config.embed_std + 0.02 * i)

    # ------------------------------------------------------------------ entry
    def enter(self, source: ExpertState, streams: tuple[str, ...], conditioning) -> ExpertState:
        """One copy of the source group's tokens per stream, each plus its stream embedding."""
        x = source.x[:, source.span(self.source_group)]
        k = len(streams)
        return ExpertState(x=torch.cat([x + self.stream_embeddings[s] for s in streams], dim=1),
                           groups=tuple(streams), lengths=(x.shape[1],) * k, extras=conditioning(k))

    # ------------------------------------------------------------------ joint attention halves
    def attn_qkv(self, layer: int, state: ExpertState):
        block = self.blocks[layer - self.fork_layer]
        q, k, v, pending = block("pre", state.x, state.extras["t_mod"], state.extras["freqs"])
        state.extras["pending"] = pending
        return q, k, v

    def attn_post(self, layer: int, state: ExpertState, attn_out: torch.Tensor) -> ExpertState:
        block = self.blocks[layer - self.fork_layer]
        spans = {g: state.span(g) for g in state.groups}
        state.x = block("post", attn_out, state.extras.pop("pending"), None, ffn=lambda h: block.ffn(h, spans))
        return state

    def predict(self, state: ExpertState, group: str) -> torch.Tensor:
        """Final hidden states ``[B, L, D]`` of a stream (its target's head decodes them)."""
        return state.x[:, state.span(group)]
