"""One attention entry point, so kernels can be swapped without touching mask logic.

``attention(q, k, v, mask)`` takes ``q`` ``[B, Lq, H, Dh]``, ``k``/``v`` ``[B, Lk, H, Dh]``
and a boolean ``mask`` ``[Lq, Lk]`` (or ``[B, 1|H, Lq, Lk]``; True = may attend) and
returns ``[B, Lq, H*Dh]``.

The kernel is a registered :class:`AttentionBackend` (hook ``register_attention_backends``),
chosen by a config's ``model.attention`` (``plan()`` checks the name) and set process-wide when a
model is built (:func:`set_backend`; the last model built picks it). Built-ins (defined here,
registered by :mod:`wamkit.components.attention` like any plugin's): ``sdpa`` (default,
``torch.nn.functional.scaled_dot_product_attention``) and ``math`` (explicit softmax, a
reference for tests). The contract suite compares every backend with ``math``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import torch
import torch.nn.functional as F


class AttentionBackend(ABC):
    """A masked attention kernel over ``[B, H, L, Dh]`` tensors."""

    kind: ClassVar[str] = "attention_backend"
    name: ClassVar[str] = ""

    @abstractmethod
    def __call__(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor,
                 mask: torch.Tensor | None) -> torch.Tensor:
        """``q`` ``[B, H, Lq, Dh]``, ``k``/``v`` ``[B, H, Lk, Dh]``, ``mask`` boolean and broadcastable
        to ``[B, H, Lq, Lk]`` (True: may attend) or None → ``[B, H, Lq, Dh]``, scaled by
        ``Dh ** -0.5``. A query row the mask leaves empty is never passed."""


class SdpaBackend(AttentionBackend):
    """``torch.nn.functional.scaled_dot_product_attention`` (flash / memory-efficient kernels where
    the device and the mask allow)."""

    name = "sdpa"

    def __call__(self, q, k, v, mask):
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)


class MathBackend(AttentionBackend):
    """Explicit ``softmax(q kᵀ / √Dh) v``: the reference the contract suite compares against."""

    name = "math"

    def __call__(self, q, k, v, mask):
        scores = (q @ k.transpose(-1, -2)) / q.shape[-1] ** 0.5
        if mask is not None:
            scores = scores.masked_fill(~mask, float("-inf"))
        return torch.softmax(scores, dim=-1) @ v


_current: AttentionBackend = SdpaBackend()
_plugin = "wamkit.core.attention"


def set_backend(backend: AttentionBackend, plugin: str = "?") -> None:
    """Make ``backend`` (an instance of a registered class) the one :func:`attention` uses in this process;
    ``plugin``: the plugin that registered it (named when its output is wrong)."""
    global _current, _plugin
    if not isinstance(backend, AttentionBackend):
        raise TypeError(f"set_backend() takes an AttentionBackend instance, got {type(backend).__name__}")
    _current, _plugin = backend, plugin


def current_backend() -> AttentionBackend:
    """The backend :func:`attention` uses now (``sdpa`` until a model or :func:`set_backend` sets one)."""
    return _current


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None,
              fp32: bool = True) -> torch.Tensor:
    """Masked multi-head attention; computed in float32 when ``fp32`` (as the reference)."""
    dtype = v.dtype
    q, k, v = (t.transpose(1, 2) for t in (q, k, v))  # [B, H, L, Dh]
    if fp32:
        q, k, v = q.float(), k.float(), v.float()
    if mask is not None:
        mask = mask.to(q.device)
    out = _current(q, k, v, mask)
    want = (*q.shape[:3], v.shape[-1])
    if not isinstance(out, torch.Tensor) or out.shape != want:  # static under torch.compile: no cost there
        from wamkit.core.errors import PluginError

        name = _current.name
        got = f"shape {tuple(out.shape)}" if isinstance(out, torch.Tensor) else type(out).__name__
        raise PluginError(f"plugin {_plugin!r}: attention_backend "
                          f"{name!r} at model.attention returned {got} for q/k/v [B, H, L, Dh] of "
                          f"{tuple(q.shape)} / {tuple(k.shape)} / {tuple(v.shape)}; expected {tuple(want)}")
    return out.transpose(1, 2).flatten(2).to(dtype)
