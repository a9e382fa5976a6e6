"""Contract checks of prediction targets (their loss, gradients and token groups); each raises
:class:`~wamkit.testing.failures.ContractError` naming the class."""

from __future__ import annotations

import math

import torch

from wamkit.testing.broadcast import Broadcasts
from wamkit.testing.failures import fail as _fail



def _target_loss(cls, env, seed):
    t = cls.build(env.config(cls), env.ctx)
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    x, batch = t.example(env.batch_size, g)
    pred = t.predict(x)
    return t, x, batch, pred, t.loss(pred, batch)


def check_target_requires(cls, env):
    """The example batch holds every key the target declares in ``requires``."""
    _, _, batch, _, _ = _target_loss(cls, env, env.seed)
    missing = [k for k in cls.requires if k not in batch]
    if missing:
        _fail(cls, f"declares requires={cls.requires} but its example batch lacks {missing}")


def check_target_loss_scalar(cls, env):
    """The loss is a finite float scalar."""
    _, _, _, _, out = _target_loss(cls, env, env.seed)
    if not isinstance(out.loss, torch.Tensor) or out.loss.ndim != 0:
        _fail(cls, f"loss must be a 0-d tensor, got {getattr(out.loss, 'shape', type(out.loss))}")
    value = float(out.loss.detach())
    if not math.isfinite(value):
        _fail(cls, f"loss is not finite: {value}")


def check_target_loss_deterministic(cls, env):
    """Same seed, same inputs → bit-identical loss, on a fresh instance and again on the same one
    (no hidden state or unseeded noise between calls)."""
    t, _, batch, pred, first = _target_loss(cls, env, env.seed)
    a = first.loss
    b = _target_loss(cls, env, env.seed)[4].loss
    if not torch.equal(a.detach(), b.detach()):
        _fail(cls, f"loss differs between two runs with the same seed: {float(a.detach())} vs {float(b.detach())}")
    again = t.loss(pred, batch).loss
    if not torch.equal(a.detach(), again.detach()):
        _fail(cls, f"loss differs between two calls with the same inputs: {float(a.detach())} vs "
                   f"{float(again.detach())}")


def check_target_no_broadcast(cls, env):
    """The loss never broadcasts the prediction up to a larger shape (a prediction of the wrong shape
    must fail, not be compared with every row of its target)."""
    t = cls.build(env.config(cls), env.ctx)
    torch.manual_seed(env.seed)
    x, batch = t.example(env.batch_size, torch.Generator().manual_seed(env.seed))
    pred = t.predict(x)
    with Broadcasts(pred) as mode:
        t.loss(pred, batch)
    if mode.found:
        _fail(cls, f"loss(): {mode.found}; predict() gave {tuple(pred.shape)}")


def check_target_gradients(cls, env):
    """The loss has non-zero gradients to its input and to every head parameter."""
    t, x, _, _, out = _target_loss(cls, env, env.seed)
    if not out.loss.requires_grad:
        _fail(cls, "loss does not require grad (detached from the prediction?)")
    head = t.head()
    params = list(head.parameters()) if head is not None else []
    leaves = ([x] if x.requires_grad else []) + params
    grads = torch.autograd.grad(out.loss, leaves, allow_unused=True)
    for name, g in zip(["input"] + [f"head param {i}" for i in range(len(params))], grads):
        if g is None or not bool(g.abs().sum() > 0):
            _fail(cls, f"no gradient reaches the {name}")


def check_target_groups(cls, env):
    """Groups a target adds are carried by its ``carrier`` stream and its rules name them."""
    t = cls.build(env.config(cls), env.ctx)
    groups = t.groups(env.ctx.geometry, env.ctx.dims)
    names = {g.name for g in groups}
    if groups and cls.carrier not in names:
        _fail(cls, f"adds groups {sorted(names)} but its carrier {cls.carrier!r} is not among them")
    from wamkit.core.masks import parse_rules

    for rule in parse_rules(t.rules()):
        if rule.query not in names and rule.key not in names:
            _fail(cls, f"rule '{rule}' does not involve any group the target adds ({sorted(names)})")
