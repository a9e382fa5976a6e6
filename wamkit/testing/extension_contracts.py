"""Contract checks of the extension kinds: mask patterns, inference modes, attention backends.

Each check raises :class:`~wamkit.testing.failures.ContractError` naming the class when it breaks
the contract its interface declares (:mod:`wamkit.core.masks`, :mod:`wamkit.core.inference`,
:mod:`wamkit.core.attention`).
"""

from __future__ import annotations

import torch

from wamkit.core.masks import MaskRuleError, checked_block
from wamkit.core.tokens import TokenGroup
from wamkit.testing.failures import fail as _fail

# groups of several lengths and frame structures: equal, shorter, longer, unstructured
_GROUPS = (
    TokenGroup("a", "video", 12, frame_size=4, first_frame=0),
    TokenGroup("b", "video", 12, frame_size=4, first_frame=3),
    TokenGroup("c", "video", 8, frame_size=4, first_frame=1),
    TokenGroup("d", "action", 5),
)


def check_mask_pattern_blocks(cls, env):
    """For every pair of the probe groups the block is boolean ``[Lq, Lk]`` (or a
    ``MaskRuleError`` for a pair the pattern cannot relate, never another exception), the same on
    a second call, and defined at least for a group with itself."""
    done, pattern = 0, cls()
    for q in _GROUPS:
        for k in _GROUPS:
            try:
                first = checked_block(pattern, "block()", q, k)
            except MaskRuleError as exc:
                if str(exc).startswith("block() gave"):
                    _fail(cls, str(exc))
                if q is k:
                    _fail(cls, f"refuses a group with itself ({q.name}, {q.length} tokens): {exc}")
                continue
            except Exception as exc:
                _fail(cls, f"raised {exc!r} for {q.name}[{q.length}] -> {k.name}[{k.length}] "
                           f"(a pair it cannot relate must raise MaskRuleError)")
            if not torch.equal(first, checked_block(pattern, "block()", q, k)):
                _fail(cls, f"gives a different block on a second call for {q.name} -> {k.name}")
            done += 1
    if done == 0:
        _fail(cls, "relates none of the probe group pairs")


def _mask_policies_using(cls, env) -> list[type]:
    return [e.obj for e in env.registry.entries("mask_policy")
            if _policy_mode(e.obj, env) == cls.name]


def _policy_mode(policy_cls, env) -> str | None:
    try:
        return policy_cls.build(env.config(policy_cls), env.ctx).inference()
    except Exception:  # a broken policy fails its own contract
        return None


def check_inference_mode_runs(cls, env):
    """A registered mask policy names the mode, and each one that does passes the in-model run
    (sampling in this mode: right shape, finite, the same under one seed)."""
    from wamkit.testing.in_model import check_in_model

    users = _mask_policies_using(cls, env)
    if not users:
        _fail(cls, "no registered mask policy's inference() names it, so nothing can sample with it "
                   "(subclass a mask policy and return this name from inference())")
    for policy in users:
        check_in_model(policy, env)


def check_attention_matches_math(cls, env):
    """Against the ``math`` reference, float32, on masks of every accepted form (none, ``[Lq, Lk]``,
    ``[B, 1, Lq, Lk]``, ``[B, H, Lq, Lk]``) and on cached-style inputs (more keys than queries):
    the output is ``[B, H, Lq, Dh]`` and within 1e-4."""
    backend, reference = cls(), env.registry.get("attention_backend", "math")()
    g = torch.Generator().manual_seed(0)
    b, h, lq, lk, dh = 2, 3, 5, 9, 8
    q = torch.randn(b, h, lq, dh, generator=g)
    k, v = torch.randn(b, h, lk, dh, generator=g), torch.randn(b, h, lk, dh, generator=g)
    base = torch.rand(lq, lk, generator=g) > 0.5
    base[:, 0] = True  # no empty row
    masks = {"none": None, "[Lq, Lk]": base, "[B, 1, Lq, Lk]": base.expand(b, 1, lq, lk).clone(),
             "[B, H, Lq, Lk]": torch.rand(b, h, lq, lk, generator=g).gt(0.5) | base}
    for label, mask in masks.items():
        try:
            out = backend(q, k, v, mask)
        except Exception as exc:
            _fail(cls, f"raised {exc!r} with a {label} mask")
        if not isinstance(out, torch.Tensor) or tuple(out.shape) != (b, h, lq, dh):
            got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
            _fail(cls, f"returned {got} with a {label} mask; expected {(b, h, lq, dh)}")
        gap = (out.float() - reference(q, k, v, mask)).abs().max().item()
        if not gap <= 1e-4:
            _fail(cls, f"differs from the math reference by {gap:.2e} with a {label} mask")


def check_attention_in_model(cls, env):
    """A tiny Fast-WAM with ``model.attention`` set to it trains and samples (the in-model run)."""
    from wamkit.testing.in_model import check_in_model

    check_in_model(cls, env)


MASK_PATTERN_CHECKS = [check_mask_pattern_blocks]
INFERENCE_MODE_CHECKS = [check_inference_mode_runs]
ATTENTION_BACKEND_CHECKS = [check_attention_matches_math, check_attention_in_model]
