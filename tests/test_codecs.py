"""Latent codecs: space-to-depth (exact rearrangement) and the Wan2.2 VAE (tiny random
checkpoint written by the test in diffusers' real layout; nothing is downloaded)."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch

from wamkit.components.codecs.fixed import SpaceToDepth, Wan22VAE
from wamkit.components.tiny_checkpoints import write_tiny_wan_vae
from wamkit.core.registry import registry


def s2d(**cfg):
    return SpaceToDepth.build(SpaceToDepth.Config(**cfg), None)


def video(b=2, t=9, h=32, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, t, h, w, generator=g) * 2 - 1


# --------------------------------------------------------------------------- space-to-depth


def test_registered_and_class_geometry_matches_default_config():
    assert registry().get("latent_codec", "space-to-depth") is SpaceToDepth
    assert registry().get("latent_codec", "wan22-vae") is Wan22VAE
    codec = s2d()
    for attr in ("channels", "spatial_factor", "temporal_factor"):
        assert getattr(SpaceToDepth, attr) == getattr(codec, attr)
    assert (SpaceToDepth.channels, SpaceToDepth.spatial_factor, SpaceToDepth.temporal_factor) == (768, 8, 4)
    small = s2d(spatial_factor=2, temporal_factor=2)
    assert (small.channels, small.spatial_factor, small.temporal_factor) == (24, 2, 2)
    assert SpaceToDepth.channels == 768  # the instance does not change the class


@pytest.mark.parametrize("s, tf", [(8, 4), (4, 2), (2, 1), (1, 3)])
@pytest.mark.parametrize("groups", [0, 2])
def test_space_to_depth_shapes_and_exact_round_trip(s, tf, groups):
    codec = s2d(spatial_factor=s, temporal_factor=tf)
    t = 1 + groups * tf
    x = video(t=t, h=2 * s * 2, w=3 * s * 2)
    z = codec.encode(x)
    assert z.shape == (2, 3 * tf * s * s, 1 + groups, x.shape[3] // s, x.shape[4] // s)
    assert z.dtype == x.dtype and z.is_contiguous()
    back = codec.decode(z)
    assert back.shape == x.shape and torch.equal(back, x)  # bit-exact


def test_space_to_depth_layout():
    """Channel order (rgb, frame in group, row in block, col in block); frame 0 repeated tf times."""
    s, tf = 2, 4
    codec = s2d(spatial_factor=s, temporal_factor=tf)
    x = video(b=1, t=1 + 2 * tf, h=4, w=6)
    z = codec.encode(x)
    for c, j, dy, dx, k, y, xx in [(0, 0, 0, 0, 0, 0, 0), (2, 3, 1, 0, 1, 1, 2), (1, 1, 0, 1, 2, 0, 1)]:
        frame = 0 if k == 0 else 1 + (k - 1) * tf + j
        ch = ((c * tf + j) * s + dy) * s + dx
        assert z[0, ch, k, y, xx] == x[0, c, frame, y * s + dy, xx * s + dx]
    first = z[:, :, 0].reshape(1, 3, tf, s * s, 2, 3)
    assert all(torch.equal(first[:, :, 0], first[:, :, j]) for j in range(tf))


def test_space_to_depth_scale():
    codec = s2d(scale=0.5)
    x = video(t=5)
    z = codec.encode(x)
    assert torch.equal(z, s2d().encode(x) * 0.5)
    assert float(z.abs().max()) <= 0.5
    assert torch.equal(codec.decode(z), x)


@pytest.mark.parametrize("shape, msg", [
    ((1, 3, 9, 30, 64), "not divisible by the spatial factor 8"),
    ((1, 3, 9, 32, 60), "not divisible by the spatial factor 8"),
    ((1, 3, 8, 32, 64), "T = 8 frames"),
    ((1, 3, 0, 32, 64), "T = 0 frames"),
    ((1, 4, 9, 32, 64), r"\[B, 3, T, H, W\]"),
    ((3, 9, 32, 64), r"\[B, 3, T, H, W\]"),
])
def test_space_to_depth_rejects_bad_video(shape, msg):
    with pytest.raises(ValueError, match=msg):
        s2d().encode(torch.zeros(shape))


def test_space_to_depth_rejects_bad_latents():
    with pytest.raises(ValueError, match=r"\[B, 768"):
        s2d().decode(torch.zeros(1, 48, 3, 4, 8))


# --------------------------------------------------------------------------- wan22-vae


@pytest.fixture(scope="module")
def tiny_vae(tmp_path_factory):
    return write_tiny_wan_vae(tmp_path_factory.mktemp("vae"), z_dim=8)


def test_wan22_vae_loads_a_tiny_checkpoint(tiny_vae):
    from diffusers import AutoencoderKLWan

    cls = registry().get("latent_codec", "wan22-vae")
    codec = cls.build(cls.Config(path=str(tiny_vae)), None)
    assert (codec.channels, codec.spatial_factor, codec.temporal_factor) == (8, 16, 4)  # from the config
    assert (cls.channels, cls.spatial_factor, cls.temporal_factor) == (48, 16, 4)  # nominal Wan2.2
    assert not codec.training and not any(p.requires_grad for p in codec.parameters())
    codec.train()
    assert not codec.training

    x = video(b=1, t=5, h=32, w=64)
    z = codec.encode(x)
    assert z.shape == (1, 8, 2, 2, 4) and z.dtype == torch.float32

    ref = AutoencoderKLWan.from_pretrained(str(tiny_vae), low_cpu_mem_usage=False).eval()
    mean = torch.tensor(ref.config.latents_mean).view(1, 8, 1, 1, 1)
    std = torch.tensor(ref.config.latents_std).view(1, 8, 1, 1, 1)
    assert not torch.equal(mean, torch.zeros_like(mean)) and not torch.equal(std, torch.ones_like(std))
    with torch.no_grad():
        mu = ref.encode(x).latent_dist.mean
        torch.testing.assert_close(z, (mu - mean) / std, rtol=0, atol=1e-6)
        back = codec.decode(z)
        want = ref.decode(z * std + mean).sample
    assert back.shape == x.shape
    torch.testing.assert_close(back, want, rtol=0, atol=1e-5)
    assert float(back.abs().max()) <= 1.0

    one = codec.encode(x[:, :, :1])  # a single frame: one latent frame
    assert one.shape == (1, 8, 1, 2, 4)
    with pytest.raises(ValueError, match="T = 4 frames"):
        codec.encode(x[:, :, :4])
    with pytest.raises(ValueError, match="spatial factor 16"):
        codec.encode(x[:, :, :, :24])


def test_wan22_vae_state_dict_is_the_diffusers_layout(tiny_vae):
    from safetensors.torch import load_file

    codec = Wan22VAE.build(Wan22VAE.Config(path=str(tiny_vae)), None)
    on_disk = load_file(str(tiny_vae / "diffusion_pytorch_model.safetensors"))
    assert set(codec.state_dict()) == {f"vae.{k}" for k in on_disk}


def test_wan22_vae_missing_path_is_a_clear_error(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match=r"`path`.*nope.*does not exist"):
        Wan22VAE.build(Wan22VAE.Config(path=str(missing)), None)
    with pytest.raises(FileNotFoundError, match=r"`path`.*has no config.json"):
        Wan22VAE.build(Wan22VAE.Config(path=str(tmp_path)), None)
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="path"):
        Wan22VAE.Config()
