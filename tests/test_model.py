"""The WAM model: cached one-pass inference equals the full masked pass, information
flow follows the mask, every mode samples, gradients reach every parameter."""

import pytest
import torch
from model_helpers import tiny_batch, tiny_model

from wamkit.core.config.presets import resolve
from wamkit.runtime.wam import WorldActionModel


def _inputs(model, seed=0):
    b = tiny_batch(model, seed=seed)
    g = model.asm.geometry
    lat = b["latents"]
    ctx = model.context(b["text"], b["proprio"])
    return lat[:, :, :g.ref_frames], lat[:, :, g.ref_frames:], b["actions"], ctx


@pytest.mark.parametrize("preset", ["fast-wam", "mt-wam"])
def test_cached_action_velocity_equals_full_masked_pass(preset):
    model = tiny_model(preset)
    ref, fut, acts, ctx = _inputs(model)
    t_v, t_a = torch.tensor([250.0, 800.0]), torch.tensor([600.0, 40.0])
    with torch.no_grad():
        _, full = model.velocities_full(ref, fut, t_v, acts, t_a, ctx)
        cache = model.prefill(ref, ctx)
        cached = model.action_velocity_cached(acts, t_a, ctx, cache)
    assert len(cache) == model.config.model.dims.num_layers
    assert (cached - full).abs().max().item() <= 1e-6
    assert full.abs().mean() > 1e-3  # a real signal, not zeros


def test_cache_holds_only_inference_video_tokens():
    model = tiny_model("mt-wam")
    ref, _, _, ctx = _inputs(model)
    with torch.no_grad():
        cache = model.prefill(ref, ctx)
    g = model.asm.geometry
    assert cache.groups[0] == ("ref_branch", "ref_action")
    assert cache.k[0].shape[1] == 2 * g.frame_tokens * g.ref_frames


@pytest.mark.parametrize("preset, depends", [("fast-wam", False), ("mt-wam", False), ("fast-wam-joint", True)])
def test_actions_see_future_video_only_under_joint(preset, depends):
    model = tiny_model(preset)
    ref, fut, acts, ctx = _inputs(model)
    t = torch.tensor([500.0, 500.0])
    with torch.no_grad():
        va1 = model.velocities_full(ref, fut, t, acts, t, ctx)[1]
        va2 = model.velocities_full(ref, fut + 1.0, t, acts, t, ctx)[1]
    assert (not torch.equal(va1, va2)) == depends


def test_reference_tokens_never_see_future_or_actions():
    """Changing noisy futures and actions leaves the reference K/V untouched (uncond)."""
    model = tiny_model("fast-wam")
    ref, fut, acts, ctx = _inputs(model)
    t = torch.tensor([500.0, 500.0])
    layout = model.layout
    with torch.no_grad():
        s1 = _states(model, ref, fut, t, acts, ctx)
        s2 = _states(model, ref, fut * 3, t, acts * 3, ctx)
    span = s1["video"].span("ref")
    assert torch.equal(s1["video"].x[:, span], s2["video"].x[:, span])
    assert not torch.equal(s1["video"].x[:, s1["video"].span("video")], s2["video"].x[:, s2["video"].span("video")])
    assert "ref" in layout


def _states(model, ref, fut, t, acts, ctx):
    states = {"video": model.backbone.embed(model._video_inputs(model.layout, ref, fut, t), ctx),
              "action": model.action_expert.embed(acts, t, ctx)}
    return model.mot.forward(states, model.layout, model.mask)[0]


def test_video_loss_ignores_actions_under_uncond():
    model = tiny_model("fast-wam")
    b = tiny_batch(model)
    l1 = model.losses(b, torch.Generator().manual_seed(3))[1]
    b2 = {**b, "actions": b["actions"] + 5}
    l2 = model.losses(b2, torch.Generator().manual_seed(3))[1]
    assert torch.equal(l1["video"].loss, l2["video"].loss)
    assert not torch.equal(l1["action"].loss, l2["action"].loss)


def test_idm_two_stage_cached_equals_full_pass_over_conditioning_copy():
    model = tiny_model("fast-wam-idm")
    ref, fut, acts, ctx = _inputs(model)
    t_a = torch.tensor([300.0, 900.0])
    inf = model.inference_layout()
    assert inf.names == ["cond_ref", "cond_video", "action"]
    with torch.no_grad():
        cache = model.prefill(ref, ctx, future=fut)
        cached = model.action_velocity_cached(acts, t_a, ctx, cache)
        _, full = model.velocities_full(ref, fut, torch.zeros(2), acts, t_a, ctx, layout=inf)
    assert (cached - full).abs().max().item() <= 1e-6


@pytest.mark.parametrize("preset", ["fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"])
def test_sampling_is_deterministic_and_finite(preset):
    model = tiny_model(preset)
    ref, _, _, ctx = _inputs(model)
    b = tiny_batch(model)
    run = lambda: model.sample_actions(ref, b["text"], b["proprio"], steps=4,  # noqa: E731
                                       generator=torch.Generator().manual_seed(7))
    a1, a2 = run(), run()
    g = model.asm.geometry
    assert a1.shape == (2, g.action_horizon, g.action_dim)
    assert torch.isfinite(a1).all() and torch.equal(a1, a2)


def test_losses_reach_every_trainable_parameter():
    model = tiny_model("fast-wam").train()
    total, outs = model.losses(tiny_batch(model), torch.Generator().manual_seed(0))
    assert set(outs) == {"video", "action"}
    total.backward()
    dead = [n for n, p in model.named_parameters() if p.requires_grad and (p.grad is None or not p.grad.any())]
    assert dead == []


def test_loss_is_deterministic_under_a_seed():
    model = tiny_model("mt-wam")
    b = tiny_batch(model)
    l1 = model.losses(b, torch.Generator().manual_seed(5))[0]
    l2 = model.losses(b, torch.Generator().manual_seed(5))[0]
    assert torch.equal(l1, l2)


def test_paper_size_parameter_counts_on_meta_device():
    cfg = resolve("fast-wam", sets=["model.size=paper", "data.image_size=[224, 224]", "data.num_frames=33",
                                    "data.action_dim=7", "data.proprio_dim=8", "model.latent_codec.path=/not/loaded",
                                    "model.text_encoder.path=/not/loaded"])
    with torch.device("meta"):
        model = WorldActionModel(cfg)
    video = sum(p.numel() for p in model.backbone.parameters())
    action = sum(p.numel() for p in model.action_expert.parameters())
    assert all(p.is_meta for p in model.parameters())
    assert 4.8e9 < video < 5.1e9, video
    assert 0.95e9 < action < 1.1e9, action
    g = model.asm.geometry
    assert g.frame_tokens == 98 and g.future_frames == 2  # LIBERO: 7x14 tokens, 3 latent frames


def test_text_kv_reuse_across_steps_is_exact():
    model = tiny_model("fast-wam")
    ref, _, acts, ctx = _inputs(model)
    with torch.no_grad():
        cache, text_cache = model.prefill(ref, ctx), {}
        for t in (900.0, 300.0):
            ta = torch.full((2,), t)
            fresh = model.action_velocity_cached(acts, ta, ctx, cache)
            reused = model.action_velocity_cached(acts, ta, ctx, cache, text_cache)
            assert torch.equal(fresh, reused)
    assert len(text_cache["cross_kv"]) == model.config.model.dims.num_layers
