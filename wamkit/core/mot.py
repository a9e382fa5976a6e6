"""Mixture of transformers: per-layer joint attention over named token groups.

Every layer, each expert with tokens active at that layer computes its own q/k/v
(``Expert.attn_qkv``); the runner concatenates them in layout order, runs **one** masked
attention (:func:`wamkit.core.attention.attention`) under the policy's mask restricted to the
active groups, slices the output back and lets each expert apply its own o-projection,
cross-attention and FFN (``Expert.attn_post``). Weights are never shared between experts.

The same loop fills a :class:`KVCache` (``record=True``): per layer, the post-RoPE K/V of
every token that took part. :meth:`MixtureOfTransformers.forward_cached` then runs only the
query experts (the actions) against the cache — the one-pass inference of Fast-WAM and,
with the branch's streams in the cache, MT-WAM's motion KV cache.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping

import torch

from wamkit.core.attention import attention
from wamkit.core.interfaces import Expert, ExpertState
from wamkit.core.masks import restrict
from wamkit.core.tokens import TokenLayout

EnterHook = Callable[[int, dict[str, ExpertState]], None]


@dataclass
class KVCache:
    """Per-layer keys/values ``[B, L_l, H, Dh]`` of the cached groups active at each layer."""

    k: list[torch.Tensor] = field(default_factory=list)
    v: list[torch.Tensor] = field(default_factory=list)
    groups: list[tuple[str, ...]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.k)


class MixtureOfTransformers:
    """Runs experts (by name) through joint attention; holds no parameters of its own."""

    def __init__(self, experts: Mapping[str, Expert], num_layers: int) -> None:
        geometry = {(e.num_heads, e.head_dim) for e in experts.values()}
        if len(geometry) != 1:
            raise ValueError(f"all experts must share heads x head_dim for joint attention, got {geometry}")
        for name, e in experts.items():
            if e.num_layers != num_layers:
                raise ValueError(f"expert {name!r} has {e.num_layers} layers, the model has {num_layers}")
        self.experts = dict(experts)
        self.num_layers = num_layers
        self._schedules: dict[int, tuple[torch.Tensor, dict]] = {}  # id(mask) → (mask, per-layer plans)
        self.checkpointing = False  # activation checkpointing per layer in training passes

    # ------------------------------------------------------------------ per-geometry plans
    def _plan(self, mask: torch.Tensor, key: tuple, build):
        """What one layer needs that depends only on the geometry (active groups, runs of
        experts, the mask block), built once per ``mask`` and ``key``. The memo holds the mask
        it was built for (so an id is never reused while its entry lives) and keeps the few
        most recent masks."""
        entry = self._schedules.get(id(mask))
        if entry is None or entry[0] is not mask:
            if len(self._schedules) >= 8:
                self._schedules.pop(next(iter(self._schedules)))
            entry = self._schedules[id(mask)] = (mask, {})
        plans = entry[1]
        plan = plans.get(key)
        if plan is None:
            plan = plans[key] = build()
        return plan

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _active(layout: TokenLayout, layer: int, states: Mapping[str, ExpertState]) -> TokenLayout:
        present = {g for s in states.values() for g in s.groups}
        return layout.select(lambda g: g.active_at(layer) and g.name in present)

    @staticmethod
    def _runs(active: TokenLayout) -> list[tuple[str, tuple[str, ...]]]:
        """Consecutive runs of groups of the same expert: ``[(expert, group names)]``."""
        runs: list[tuple[str, list[str]]] = []
        for g in active:
            if runs and runs[-1][0] == g.expert:
                runs[-1][1].append(g.name)
            else:
                if any(r[0] == g.expert for r in runs):
                    raise ValueError(f"expert {g.expert!r}'s token groups must be contiguous in the layout "
                                     f"(order: {', '.join(active.names)})")
                runs.append((g.expert, [g.name]))
        return [(e, tuple(n)) for e, n in runs]

    @staticmethod
    def _qkv(expert: Expert, layer: int, state: ExpertState, names: tuple[str, ...]):
        if state.groups != names:
            raise ValueError(f"expert state holds groups {state.groups}, layer {layer} needs {names}")
        return expert.attn_qkv(layer, state)

    # ------------------------------------------------------------------ joint pass
    def forward(self, states: dict[str, ExpertState], layout: TokenLayout, mask: torch.Tensor,
                record: bool = False, enter: EnterHook | None = None) -> tuple[dict[str, ExpertState], KVCache | None]:
        """Run all layers jointly. ``mask`` is ``[S, S]`` over ``layout``; each layer uses
        its block for the groups active there. ``enter(layer, states)`` may add expert
        states before a layer (a branch forking from the backbone)."""
        cache = KVCache() if record else None
        for layer in range(self.num_layers):
            if enter is not None:
                enter(layer, states)
            present = tuple(g for s in states.values() for g in s.groups)

            def build(layer=layer, present=present):
                active = self._active(layout, layer, states)
                return tuple(active.names), self._runs(active), restrict(mask, layout, active)

            names, runs, m = self._plan(mask, (layout.key, layer, present), build)
            if self.checkpointing and cache is None and torch.is_grad_enabled():
                self._layer_checkpointed(layer, runs, m, states)
                continue
            k, v = self._layer(layer, runs, m, states)
            if cache is not None:
                cache.k.append(k)
                cache.v.append(v)
                cache.groups.append(names)
        return states, cache

    def _layer(self, layer: int, runs, mask: torch.Tensor, states: dict[str, ExpertState],
               past: tuple[torch.Tensor, torch.Tensor] | None = None):
        """One joint layer over the experts of ``runs``, in place in ``states``; its K/V.
        ``past``: cached keys/values the queries also attend to, placed before their own."""
        qkv = [self._qkv(self.experts[e], layer, states[e], group_names) for e, group_names in runs]
        q, k, v = (torch.cat(parts, dim=1) for parts in zip(*qkv))
        if past is None:
            out = attention(q, k, v, mask)
        else:
            out = attention(q, torch.cat([past[0], k], 1), torch.cat([past[1], v], 1), mask)
        start = 0
        for (e, _), (qe, _, _) in zip(runs, qkv):
            n = qe.shape[1]
            states[e] = self.experts[e].attn_post(layer, states[e], out[:, start:start + n])
            start += n
        return k, v

    def _layer_checkpointed(self, layer: int, runs, mask: torch.Tensor, states: dict[str, ExpertState]) -> None:
        """:meth:`_layer` under activation checkpointing: only each expert's input ``x`` is kept,
        the layer runs again in the backward pass (``train.activation_checkpointing``)."""
        from torch.utils.checkpoint import checkpoint

        experts = [e for e, _ in runs]

        def run(*xs):
            for e, x in zip(experts, xs):
                states[e].x = x
            self._layer(layer, runs, mask, states)
            return tuple(states[e].x for e in experts)

        outs = checkpoint(run, *(states[e].x for e in experts), use_reentrant=False)
        for e, x in zip(experts, outs):
            states[e].x = x

    # ------------------------------------------------------------------ cached pass
    def forward_cached(self, states: dict[str, ExpertState], cache: KVCache, layout: TokenLayout,
                       mask: torch.Tensor) -> dict[str, ExpertState]:
        """Run only the experts in ``states`` (the queries) against ``cache``.

        ``layout``/``mask`` describe the whole inference sequence (cached groups and
        queries); the query rows of ``mask`` are reused, with columns ordered
        ``[cached groups of the layer | query groups]``.
        """
        if len(cache) != self.num_layers:
            raise ValueError(f"cache has {len(cache)} layers, the model has {self.num_layers}")
        for layer in range(self.num_layers):
            cached = cache.groups[layer]
            present = tuple(g for s in states.values() for g in s.groups)

            def build(layer=layer, cached=cached):
                active = self._active(layout, layer, states)
                cols = layout.select(lambda g: g.name in cached)
                if [g.name for g in cols] != list(cached):
                    raise ValueError(f"cached groups {cached} are not in layout order")
                idx = lambda lay: torch.cat([torch.arange(layout.span(g.name).start,  # noqa: E731
                                                          layout.span(g.name).stop) for g in lay])
                rows, colidx = idx(active), torch.cat([idx(cols), idx(active)])
                return self._runs(active), mask[rows][:, colidx.to(mask.device)]

            runs, m = self._plan(mask, ("cached", layout.key, layer, present, cached), build)
            self._layer(layer, runs, m, states, past=(cache.k[layer], cache.v[layer]))
        return states
