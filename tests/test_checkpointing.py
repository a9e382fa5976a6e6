"""Activation checkpointing (``train.activation_checkpointing``) recomputes each joint layer in
the backward pass: the losses and every parameter's gradient equal the plain pass, with the
branch forking mid-stack (mt-wam) and without (fast-wam), and fewer activations are kept."""

from __future__ import annotations

import pytest
import torch
from model_helpers import tiny_batch, tiny_model


def _pass(model, batch):
    model.zero_grad(set_to_none=True)
    loss, _ = model.losses(batch, torch.Generator().manual_seed(3))
    loss.backward()
    return loss.detach(), {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


def _saved_bytes(model, batch) -> int:
    """Bytes of the tensors autograd keeps for the backward pass of one training pass."""
    total = 0

    def pack(t):
        nonlocal total
        total += t.numel() * t.element_size()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        model.losses(batch, torch.Generator().manual_seed(3))
    return total


@pytest.mark.parametrize("preset", ["fast-wam", "mt-wam"])
def test_checkpointed_training_pass_equals_the_plain_one(preset):
    model = tiny_model(preset).train()
    batch = tiny_batch(model, batch_size=2)
    plain_loss, plain_grads = _pass(model, batch)
    plain_saved = _saved_bytes(model, batch)
    model.mot.checkpointing = True
    ckpt_loss, ckpt_grads = _pass(model, batch)
    assert torch.equal(plain_loss, ckpt_loss)
    assert plain_grads.keys() == ckpt_grads.keys() and len(plain_grads) == len(list(model.parameters()))
    for name, g in plain_grads.items():
        torch.testing.assert_close(ckpt_grads[name], g, rtol=1e-5, atol=1e-7, msg=name)
    assert _saved_bytes(model, batch) < 0.8 * plain_saved  # at tiny size the embeddings and heads weigh in


def test_the_config_switch_reaches_the_model():
    assert not tiny_model("fast-wam").mot.checkpointing
    assert tiny_model("fast-wam", "train.activation_checkpointing=true").mot.checkpointing
