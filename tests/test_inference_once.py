"""What depends only on the geometry — sub-layouts, mask blocks and their index tensors, rotary
tables — is built once per model, not in each denoising step of each replan: a second replan
does none of that work, in every inference mode, and gives the same actions."""

from __future__ import annotations

import pytest
import torch
from model_helpers import tiny_batch, tiny_model

import wamkit.components.models.action_dit as action_dit
import wamkit.components.models.layers as layers
import wamkit.core.mot as mot
import wamkit.runtime.wam as wam
from wamkit.core.tokens import TokenLayout


@pytest.fixture
def counted(monkeypatch):
    calls = {"restrict": 0, "select": 0, "rope_table": 0}

    def counting(name, fn):
        def wrapper(*args, **kwargs):
            calls[name] += 1
            return fn(*args, **kwargs)
        return wrapper

    for module in (mot, wam):
        monkeypatch.setattr(module, "restrict", counting("restrict", module.restrict))
    monkeypatch.setattr(TokenLayout, "select", counting("select", TokenLayout.select))
    for module in (layers, action_dit):
        monkeypatch.setattr(module, "rope_table", counting("rope_table", module.rope_table))
    return calls


@pytest.mark.parametrize("preset", ["fast-wam", "mt-wam", "fast-wam-joint", "fast-wam-idm", "fast-wam-no-video"])
def test_a_second_replan_rebuilds_no_layout_mask_or_rotary_table(preset, counted):
    model = tiny_model(preset)
    batch = tiny_batch(model, batch_size=1)
    ref = batch["latents"][:, :, :model.asm.geometry.ref_frames]
    noise = torch.randn(1, model.asm.geometry.action_horizon, model.asm.geometry.action_dim,
                        generator=torch.Generator().manual_seed(1))

    def replan():
        return model.sample_actions(ref, batch["text"], batch["proprio"], steps=4, noise=noise,
                                    generator=torch.Generator().manual_seed(2))

    first = replan()
    assert sum(counted.values()) > 0  # the first replan builds them (the counters see that work)
    counted.update(dict.fromkeys(counted, 0))
    second = replan()
    assert counted == {"restrict": 0, "select": 0, "rope_table": 0}
    assert torch.equal(first, second)
