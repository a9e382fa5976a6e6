"""Built-in flow-matching targets: masking of padded frames/steps and time weighting."""

import pytest
import torch

from wamkit.core.registry import registry
from wamkit.testing import tiny_context


def _target(name, **cfg):
    cls = registry().get("target", name)
    return cls.build(cls.Config(**cfg), tiny_context())


@pytest.mark.parametrize("name", ["video-flow", "action-flow"])
def test_invalid_positions_do_not_count(name):
    t = _target(name)
    pred, batch = t.example(2, torch.Generator().manual_seed(0))
    key = t.key
    valid = batch[f"{key}.valid"]
    valid[:, -1] = False
    base = t.loss(pred, batch).loss
    moved = pred.detach().clone()
    if name == "video-flow":
        moved[:, :, -1] += 100.0  # an invalid future latent frame
    else:
        moved[:, -1] += 100.0     # a padded action step
    assert torch.equal(t.loss(moved, batch).loss, base.detach())
    moved[:, 0] += 1.0
    assert not torch.equal(t.loss(moved, batch).loss, base.detach())


def test_time_weighting_scales_per_sample():
    weighted, plain = _target("action-flow"), _target("action-flow", time_weighting=False)
    pred, batch = weighted.example(2, torch.Generator().manual_seed(1))
    per = (pred - batch["action.target"]).pow(2).mean(-1)
    per = (per * batch["action.valid"]).sum(1) / batch["action.valid"].sum(1)
    w = weighted.flow.weight(batch["action.sigma"])
    assert torch.allclose(plain.loss(pred, batch).loss, per.mean())
    assert torch.allclose(weighted.loss(pred, batch).loss, (per * w).mean())


def test_shape_mismatch_is_reported():
    t = _target("video-flow")
    pred, batch = t.example(2, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match=r"video-flow: prediction \(2, 4, 1"):
        t.loss(pred[:, :, :1], batch)
