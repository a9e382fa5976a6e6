"""One attention entry point, so kernels can be swapped without touching mask logic.

``attention(q, k, v, mask)`` takes ``q`` ``[B, Lq, H, Dh]``, ``k``/``v`` ``[B, Lk, H, Dh]``
and a boolean ``mask`` ``[Lq, Lk]`` (or ``[B, 1|H, Lq, Lk]``; True = may attend) and
returns ``[B, Lq, H*Dh]``. The backend is chosen with :func:`set_backend` or the
``WAMKIT_ATTENTION`` environment variable: ``sdpa`` (default,
``torch.nn.functional.scaled_dot_product_attention``) or ``math`` (explicit softmax, a
reference for tests).
"""

from __future__ import annotations

import os
from typing import Callable

import torch
import torch.nn.functional as F

Backend = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None], torch.Tensor]


def _sdpa(q, k, v, mask):
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


def _math(q, k, v, mask):
    scores = (q @ k.transpose(-1, -2)) / q.shape[-1] ** 0.5
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return scores.softmax(dim=-1) @ v


BACKENDS: dict[str, Backend] = {"sdpa": _sdpa, "math": _math}
_backend = os.environ.get("WAMKIT_ATTENTION", "sdpa")


def set_backend(name: str) -> None:
    global _backend
    if name not in BACKENDS:
        raise ValueError(f"unknown attention backend {name!r} (allowed: {', '.join(BACKENDS)})")
    _backend = name


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None,
              fp32: bool = True) -> torch.Tensor:
    """Masked multi-head attention; computed in float32 when ``fp32`` (as the reference)."""
    dtype = v.dtype
    q, k, v = (t.transpose(1, 2) for t in (q, k, v))  # [B, H, L, Dh]
    if fp32:
        q, k, v = q.float(), k.float(), v.float()
    if mask is not None:
        mask = mask.to(q.device)
    out = BACKENDS[_backend](q, k, v, mask)
    return out.transpose(1, 2).flatten(2).to(dtype)
