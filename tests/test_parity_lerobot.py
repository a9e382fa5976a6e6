"""Parity with an implementation nobody here wrote: lerobot's Fast-WAM port
(``lerobot.policies.fastwam.wan``). Same random weights, same inputs → same outputs."""

import warnings

import pytest
import torch
from model_helpers import tiny_model

from wamkit.core.weights import convert_fastwam_state_dict
from wamkit.testing.reference import joint_mask_rows, lerobot_fastwam

wan = pytest.importorskip("lerobot.policies.fastwam.wan")
warnings.filterwarnings("ignore", message=".*autocast.*")


@pytest.fixture(scope="module")
def pair():
    model = tiny_model("fast-wam", "data.cameras=[a]", "data.image_size=[64, 32]",
                       "model.targets.video.predict=velocity")  # lerobot's Fast-WAM predicts velocity
    video, action, mot = lerobot_fastwam(model.config.model.dims, model.asm.geometry, std=0.1, seed=1)
    mot.eval()
    missing, unexpected = model.load_state_dict(convert_fastwam_state_dict(mot.state_dict()), strict=False)
    assert missing == ["proprio_encoder.weight", "proprio_encoder.bias"] and unexpected == []
    return model, video, action, mot


def _data(model, seed=0):
    g, d = model.asm.geometry, model.config.model.dims
    gen = torch.Generator().manual_seed(seed)
    lat = torch.randn(2, g.latent_channels, 1 + g.future_frames, g.grid[0] * 2, g.grid[1] * 2, generator=gen)
    ctx = torch.randn(2, 6, d.text_dim, generator=gen)
    acts = torch.randn(2, g.action_horizon, g.action_dim, generator=gen)
    return lat, ctx, acts


def _reference_joint(video, action, mot, lat, ctx, acts, tv, ta):
    pv = video.pre_dit(lat, tv, ctx, fuse_vae_embedding_in_latents=True)
    pa = action.pre_dit(acts, ta, ctx)
    mask = joint_mask_rows(video, pv, pa["tokens"].shape[1])
    out = mot({"video": pv["tokens"], "action": pa["tokens"]}, mask,
              {"video": pv["freqs"], "action": pa["freqs"]},
              {"video": {"context": pv["context"], "mask": pv["context_mask"]},
               "action": {"context": pa["context"], "mask": pa["context_mask"]}},
              {"video": pv["t_mod"], "action": pa["t_mod"]})
    return video.post_dit(out["video"], pv), action.post_dit(out["action"], pa), mask, pv, pa


def test_video_and_action_experts_match(pair):
    model, video, action, mot = pair
    lat, ctx, acts = _data(model)
    tv, ta = torch.tensor([300.0, 700.0]), torch.tensor([500.0, 100.0])
    with torch.no_grad():
        ref_v, ref_a, *_ = _reference_joint(video, action, mot, lat, ctx, acts, tv, ta)
        our_v, our_a = model.velocities_full(lat[:, :, :1], lat[:, :, 1:], tv, acts, ta, ctx)
    assert (our_v - ref_v[:, :, 1:]).abs().max().item() <= 1e-5
    assert (our_a - ref_a).abs().max().item() <= 1e-5
    assert ref_a.abs().mean() > 1e-2


def test_cached_action_denoising_matches(pair):
    model, video, action, mot = pair
    lat, ctx, acts = _data(model, seed=1)
    ref = lat[:, :, :1]
    with torch.no_grad():
        pv = video.pre_dit(ref, torch.zeros(2), ctx, fuse_vae_embedding_in_latents=True)
        sv = pv["tokens"].shape[1]
        cache = mot.prefill_video_cache(pv["tokens"], pv["freqs"], pv["t_mod"],
                                        {"context": pv["context"], "mask": pv["context_mask"]},
                                        torch.ones(sv, sv, dtype=torch.bool))
        ours_cache = model.prefill(ref, ctx)
        sa = acts.shape[1]
        joint = torch.ones(sv + sa, sv + sa, dtype=torch.bool)
        joint[:sv, sv:] = False
        for t in (900.0, 400.0, 20.0):
            ta = torch.full((2,), t)
            pa = action.pre_dit(acts, ta, ctx)
            x = mot.forward_action_with_video_cache(pa["tokens"], pa["freqs"], pa["t_mod"],
                                                    {"context": pa["context"], "mask": pa["context_mask"]},
                                                    cache, joint, sv)
            ref_v = action.post_dit(x, pa)
            ours = model.action_velocity_cached(acts, ta, ctx, ours_cache)
            assert (ours - ref_v).abs().max().item() <= 1e-5
