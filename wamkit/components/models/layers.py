"""Building blocks shared by the Wan-style experts.

* float32 RMSNorm and LayerNorm (Wan computes norms in float32 whatever the weights' dtype);
* sinusoidal time embedding ``[cos | sin]`` computed in float64;
* rotary tables (angles in float64, kept as float32 cos/sin) applied to ``[B, L, H, Dh]``;
* :class:`ProjectedAttention`: q/k/v/o with RMSNorm on q and k over the whole attention
  width (``hidden → H·Dh → hidden``, so experts of different widths share attention);
* :class:`WanBlock`: adaLN-modulated self-attention, un-gated text cross-attention,
  modulated GELU FFN — split into the two halves the joint (MoT) attention needs.

Parameter names follow the original Wan2.2 layout (``self_attn.q``, ``norm3``, ``ffn.0``,
``modulation``...), so checkpoints load without renaming.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from wamkit.core.attention import attention
from wamkit.core.interfaces import CompileRegion


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float = 1e-6) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = x.float()
        return (xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + self.eps)).type_as(x) * self.weight


class LayerNorm32(nn.LayerNorm):
    """LayerNorm computed in float32 (affine optional, off by default as in Wan)."""

    def __init__(self, dim: int, eps: float = 1e-6, affine: bool = False) -> None:
        super().__init__(dim, eps=eps, elementwise_affine=affine)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        w = self.weight.float() if self.weight is not None else None
        b = self.bias.float() if self.bias is not None else None
        return F.layer_norm(x.float(), self.normalized_shape, w, b, self.eps).type_as(x)


def sinusoidal(dim: int, t: torch.Tensor) -> torch.Tensor:
    """``[N] → [N, dim]``: ``[cos(t·f) | sin(t·f)]``, ``f_i = 10000^(−i/half)``, in float64."""
    if dim % 2:
        raise ValueError(f"sinusoidal embedding width must be even, got {dim}")
    half = dim // 2
    t = t.double().flatten()
    freqs = torch.pow(10000.0, -torch.arange(half, dtype=torch.float64, device=t.device) / half)
    angle = torch.outer(t, freqs)
    return torch.cat([angle.cos(), angle.sin()], dim=1)


def rope_table(positions: torch.Tensor, dim: int, theta: float = 10000.0) -> torch.Tensor:
    """Rotations ``[N, dim/2]`` (complex128) for integer ``positions`` ``[N]``."""
    inv = 1.0 / torch.pow(theta, torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    angle = torch.outer(positions.double().cpu(), inv)
    return torch.polar(torch.ones_like(angle), angle)


def rope_3d_dims(head_dim: int) -> tuple[int, int, int]:
    """Real widths of the (frame, row, col) parts of a head: Wan's 44/42/42 split at 128."""
    if head_dim % 2:
        raise ValueError(f"head_dim must be even for RoPE, got {head_dim}")
    hw = 2 * (head_dim // 6)
    return head_dim - 2 * hw, hw, hw


def rope_3d(frames: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, head_dim: int,
            theta: float = 10000.0) -> torch.Tensor:
    """Per-token rotations ``[L, head_dim/2]`` from (frame, row, col) positions ``[L]`` each."""
    dt, dh, dw = rope_3d_dims(head_dim)
    return torch.cat([rope_table(frames, dt, theta), rope_table(rows, dh, theta),
                      rope_table(cols, dw, theta)], dim=-1)


class RopeTables:
    """Rotary tables built once per geometry (key) and device, kept as real float32
    ``[L, Dh/2, 2]`` (cos, sin) — what :func:`apply_rope` multiplies by — so no denoising step
    or layer rebuilds or converts them, and the rotation is plain real arithmetic that
    ``torch.compile`` fuses (it does not generate code for complex numbers)."""

    def __init__(self) -> None:
        self._tables: dict[tuple, torch.Tensor] = {}

    def get(self, key: tuple, device: torch.device, build) -> torch.Tensor:
        """The table of ``key`` on ``device``; ``build()`` gives it (complex128, any device) once."""
        full = (*key, str(device))
        table = self._tables.get(full)
        if table is None:
            table = self._tables[full] = cos_sin(build()).to(device)
        return table


def cos_sin(rotations: torch.Tensor) -> torch.Tensor:
    """Complex rotations ``[L, n]`` → float32 ``[L, n, 2]`` (cos, sin)."""
    return torch.stack([rotations.real, rotations.imag], dim=-1).float()


def apply_rope(x: torch.Tensor, freqs: torch.Tensor) -> torch.Tensor:
    """Rotate ``x`` ``[B, L, H, Dh]`` (pairs of channels) by ``freqs``: float32 ``[L, Dh/2, 2]``
    (cos, sin; :class:`RopeTables`) or complex ``[L, Dh/2]``.

    Angles are built in float64 (:func:`rope_table`); the rotation itself runs in float32,
    which keeps parity with the reference's float64 path to ~1e-7."""
    if freqs.is_complex():
        freqs = cos_sin(freqs)
    if freqs.device != x.device:
        freqs = freqs.to(x.device)
    b, l, h, d = x.shape
    pairs = x.float().reshape(b, l, h, d // 2, 2)
    re, im = pairs.unbind(-1)
    cos, sin = freqs[None, :, None, :, 0], freqs[None, :, None, :, 1]
    out = torch.stack([re * cos - im * sin, re * sin + im * cos], dim=-1).flatten(3)
    return out.to(x.dtype)


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class ProjectedAttention(nn.Module):
    """q/k/v ``hidden → H·Dh`` with RMSNorm on q and k, and ``o: H·Dh → hidden``."""

    def __init__(self, dim: int, num_heads: int, head_dim: int, eps: float) -> None:
        super().__init__()
        inner = num_heads * head_dim
        self.num_heads, self.head_dim = num_heads, head_dim
        self.q, self.k, self.v = nn.Linear(dim, inner), nn.Linear(dim, inner), nn.Linear(dim, inner)
        self.o = nn.Linear(inner, dim)
        self.norm_q, self.norm_k = RMSNorm(inner, eps), RMSNorm(inner, eps)

    def heads(self, x: torch.Tensor) -> torch.Tensor:
        return x.unflatten(-1, (self.num_heads, self.head_dim))

    def qkv(self, x: torch.Tensor, kv: torch.Tensor | None = None):
        """``[B, L, H, Dh]`` each; keys/values from ``kv`` when given (cross-attention)."""
        kv = x if kv is None else kv
        return (self.heads(self.norm_q(self.q(x))), self.heads(self.norm_k(self.k(kv))),
                self.heads(self.v(kv)))


class WanBlock(CompileRegion):
    """One Wan DiT block, in two halves around the joint attention.

    ``pre``: modulation, norm, q/k/v (+ RoPE); ``post``: gated o-projection residual,
    text cross-attention (no gate), modulated FFN with gated residual.
    Modulation ``t_mod`` is ``[B, 6, D]`` (one time per sample) or ``[B, L, 6, D]`` (per token).
    """

    def __init__(self, dim: int, num_heads: int, head_dim: int, ffn_dim: int, eps: float = 1e-6,
                 cross_attn: bool = True) -> None:
        super().__init__()
        self.norm1 = LayerNorm32(dim, eps)
        self.self_attn = ProjectedAttention(dim, num_heads, head_dim, eps)
        self.has_cross = cross_attn
        if cross_attn:
            self.norm3 = LayerNorm32(dim, eps, affine=True)
            self.cross_attn = ProjectedAttention(dim, num_heads, head_dim, eps)
        self.norm2 = LayerNorm32(dim, eps)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_dim), nn.GELU(approximate="tanh"), nn.Linear(ffn_dim, dim))
        self.modulation = nn.Parameter(torch.randn(1, 6, dim) / dim**0.5)

    def forward(self, half: str, *args, **kwargs):
        """``block("pre", ...)`` / ``block("post", ...)``: both halves enter through
        ``__call__``, so per-block wrappers (FSDP, hooks, checkpointing) see them."""
        if half == "pre":
            return self.pre(*args, **kwargs)
        if half == "post":
            return self.post(*args, **kwargs)
        raise ValueError(f"WanBlock half must be 'pre' or 'post', got {half!r}")

    def split_modulation(self, t_mod: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Six ``[B, 1|L, D]`` tensors: shift/scale/gate for attention, then for the FFN."""
        if t_mod.ndim == 4:  # per token [B, L, 6, D]
            mod = self.modulation.unsqueeze(0).to(t_mod.dtype) + t_mod
            return tuple(m.squeeze(2) for m in mod.chunk(6, dim=2))
        mod = self.modulation.to(t_mod.dtype) + t_mod  # [B, 6, D]
        return tuple(mod.chunk(6, dim=1))

    def pre(self, x: torch.Tensor, t_mod: torch.Tensor, freqs: torch.Tensor):
        """Returns ``(q, k, v, pending)``; ``pending`` carries what :meth:`post` needs."""
        shift_a, scale_a, gate_a, shift_f, scale_f, gate_f = self.split_modulation(t_mod)
        q, k, v = self.self_attn.qkv(modulate(self.norm1(x), shift_a, scale_a))
        q, k = apply_rope(q, freqs), apply_rope(k, freqs)
        return q, k, v, (x, gate_a, shift_f, scale_f, gate_f)

    def cross_kv(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Text cross-attention keys and values ``[B, Lt, H, Dh]`` of ``context`` (embedded)."""
        attn = self.cross_attn
        return attn.heads(attn.norm_k(attn.k(context))), attn.heads(attn.v(context))

    def post(self, attn_out: torch.Tensor, pending, context: torch.Tensor | None,
             context_mask: torch.Tensor | None = None, ffn: nn.Module | None = None,
             cross_kv: dict | None = None, layer: int = 0) -> torch.Tensor:
        """``cross_kv`` (inference only): a dict that keeps each layer's text K/V, so
        repeated denoising steps with the same context compute them once."""
        x, gate_a, shift_f, scale_f, gate_f = pending
        x = x + gate_a * self.self_attn.o(attn_out)
        if self.has_cross and context is not None:
            attn = self.cross_attn
            q = attn.heads(attn.norm_q(attn.q(self.norm3(x))))
            if cross_kv is not None and layer in cross_kv:
                k, v = cross_kv[layer]
            else:
                k, v = self.cross_kv(context)
                if cross_kv is not None:
                    cross_kv[layer] = (k, v)
            mask = None if context_mask is None else context_mask[:, None, None, :]
            x = x + attn.o(attention(q, k, v, mask))
        return x + gate_f * (ffn if ffn is not None else self.ffn)(modulate(self.norm2(x), shift_f, scale_f))


def time_mlps(freq_dim: int, dim: int) -> tuple[nn.Sequential, nn.Sequential]:
    """``time_embedding`` (sinusoid → D) and ``time_projection`` (D → 6·D) MLPs."""
    return (nn.Sequential(nn.Linear(freq_dim, dim), nn.SiLU(), nn.Linear(dim, dim)),
            nn.Sequential(nn.SiLU(), nn.Linear(dim, dim * 6)))


def embed_time(time_embedding: nn.Module, time_projection: nn.Module, freq_dim: int,
               t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow times ``t`` ``[...]`` → ``(e [..., D], t_mod [..., 6, D])``."""
    w = time_embedding[0].weight
    e = time_embedding(sinusoidal(freq_dim, t).to(device=w.device, dtype=torch.float32).to(w.dtype))
    e = e.reshape(*t.shape, e.shape[-1])
    return e, time_projection(e).unflatten(-1, (6, e.shape[-1]))


def wan_init(module: nn.Module, embeddings: tuple[nn.Module, ...]) -> None:
    """Wan's init: Xavier-uniform linears with zero bias, N(0, 0.02) for the embedding MLPs."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.xavier_uniform_(m.weight)
            nn.init.zeros_(m.bias)
    for emb in embeddings:
        for m in emb:
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, std=0.02)


def text_mlp(text_dim: int, dim: int) -> nn.Sequential:
    """``text_embedding``: Linear → GELU(tanh) → Linear."""
    return nn.Sequential(nn.Linear(text_dim, dim), nn.GELU(approximate="tanh"), nn.Linear(dim, dim))
