"""Action DiT: the action expert of a World Action Model (Fast-WAM's ActionDiT).

Notable features:

* same depth and head geometry as the video expert (required by the joint attention),
  its own narrower hidden width: q/k/v are ``D_a → H·Dh`` and ``o`` is ``H·Dh → D_a``;
* ``action_encoder`` Linear on the noisy chunk ``[B, Ha, A]``; **one flow time per
  sample** (``t_mod`` ``[B, 6, D_a]`` shared by all action tokens);
* **1-D RoPE** over the whole head at positions 0..Ha−1;
* its own text cross-attention (``text_embedding`` on the same text + proprio context);
* a plain Linear output head (no adaLN), as the reference.

Parameter names follow the reference ActionDiT (``action_encoder``, ``blocks.N.*``, ``head``).
"""

from __future__ import annotations

from typing import Literal, Mapping

import torch
from pydantic import Field
from torch import nn

from wamkit.components.models.layers import RopeTables, WanBlock, embed_time, rope_table, text_mlp, time_mlps, wan_init
from wamkit.core.interfaces import ActionExpert, BuildContext, ComponentConfig, ExpertState
from wamkit.core.weights import init_action_expert_from_backbone


class ActionDiT(ActionExpert):
    """Action diffusion transformer (Fast-WAM action expert)."""

    name = "action-dit"

    class Config(ComponentConfig):
        type: Literal["action-dit"] = Field(default="action-dit", description="Fast-WAM action DiT.")
        eps: float = Field(default=1e-6, gt=0, description="Epsilon of every norm.")
        rope_theta: float = Field(default=10000.0, gt=0, description="RoPE base θ.")
        init: Literal["from-backbone", "wan", "random"] = Field(
            default="from-backbone",
            description="'from-backbone': every tensor but action_encoder/head interpolated from the video expert "
                        "with fan-in scaling (the reference); 'wan': Xavier linears, N(0, 0.02) embeddings; "
                        "'random': PyTorch defaults.")

    def __init__(self, config: Config, ctx: BuildContext) -> None:
        super().__init__()
        self.rope = RopeTables()  # per geometry, built on first use
        d, g = ctx.dims, ctx.geometry
        self.config = config
        self.dim, self.freq_dim = d.action_hidden_dim, d.freq_dim
        self.num_layers, self.num_heads, self.head_dim = d.num_layers, d.num_heads, d.head_dim
        self.action_dim = g.action_dim
        self.action_encoder = nn.Linear(g.action_dim, self.dim)
        self.text_embedding = text_mlp(d.text_dim, self.dim)
        self.time_embedding, self.time_projection = time_mlps(d.freq_dim, self.dim)
        self.blocks = nn.ModuleList(
            WanBlock(self.dim, d.num_heads, d.head_dim, d.action_ffn_dim, config.eps) for _ in range(d.num_layers))
        self.head = nn.Linear(self.dim, g.action_dim)
        if config.init in ("wan", "from-backbone"):  # from-backbone: the model overwrites later
            wan_init(self, (self.text_embedding, self.time_embedding))

    def embed(self, actions: torch.Tensor, timesteps: torch.Tensor, context: torch.Tensor,
              context_cache: dict | None = None) -> ExpertState:
        """``context_cache`` (inference): a dict reused across denoising steps of one replan
        that keeps the embedded context and each layer's text K/V."""
        if actions.ndim != 3 or actions.shape[-1] != self.action_dim:
            raise ValueError(f"{self.name}: actions must be [B, Ha, {self.action_dim}], got {tuple(actions.shape)}")
        dtype = self.action_encoder.weight.dtype
        b, n, _ = actions.shape
        e, t_mod = embed_time(self.time_embedding, self.time_projection, self.freq_dim, timesteps.expand(b))
        if context_cache is None:
            emb, cross_kv = self.text_embedding(context.to(dtype)), None
        else:
            if "context" not in context_cache:
                context_cache["context"] = self.text_embedding(context.to(dtype))
            emb, cross_kv = context_cache["context"], context_cache.setdefault("cross_kv", {})
        freqs = self.rope.get((n,), actions.device,
                              lambda: rope_table(torch.arange(n), self.head_dim, self.config.rope_theta))
        return ExpertState(
            x=self.action_encoder(actions.to(dtype)), groups=("action",), lengths=(n,),
            extras={"t_mod": t_mod, "freqs": freqs, "context": emb, "cross_kv": cross_kv},
        )

    def init_from_backbone(self, backbone_state: Mapping[str, torch.Tensor]) -> None:
        """``init: from-backbone``: same-named video-expert tensors, each mismatched dimension
        interpolated (:func:`wamkit.core.weights.init_action_expert_from_backbone`)."""
        if self.config.init == "from-backbone":
            init_action_expert_from_backbone(self, backbone_state)

    def context_cache(self, context: torch.Tensor) -> dict:
        """The embedded context and every layer's text K/V, computed once per replan."""
        emb = self.text_embedding(context.to(self.action_encoder.weight.dtype))
        return {"context": emb, "cross_kv": {i: blk.cross_kv(emb) for i, blk in enumerate(self.blocks)}}

    def attn_qkv(self, layer: int, state: ExpertState):
        q, k, v, pending = self.blocks[layer]("pre", state.x, state.extras["t_mod"], state.extras["freqs"])
        state.extras["pending"] = pending
        return q, k, v

    def attn_post(self, layer: int, state: ExpertState, attn_out: torch.Tensor) -> ExpertState:
        state.x = self.blocks[layer]("post", attn_out, state.extras.pop("pending"), state.extras["context"],
                                          cross_kv=state.extras.get("cross_kv"), layer=layer)
        return state

    def predict(self, state: ExpertState, group: str = "action") -> torch.Tensor:
        return self.head(state.x[:, state.span(group)])
