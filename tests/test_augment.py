"""``data.augment``: one draw of shift and colour jitter per clip and camera, seeded per sample,
refused where it cannot hold, and a training run that uses it resumes exactly."""

import pytest
import torch
from model_helpers import run_overlay

from wamkit.core.config.presets import resolve
from wamkit.core.config.sections import AugmentConfig
from wamkit.core.errors import ConfigError
from wamkit.runtime.data.augment import ClipAugment
from wamkit.runtime.train import checkpoint as ck
from wamkit.runtime.train.pipeline import caches_latents
from wamkit.runtime.train.trainer import Trainer
from wamkit.testing.datasets import write_tiny_dataset


def _gens(*seeds):
    return [torch.Generator().manual_seed(s) for s in seeds]


def _moving_clip(t=5, h=32, w=32):
    """``[3, T, H, W]`` in [-1, 1]: a bright square that moves one pixel right per frame on a gradient."""
    clip = torch.linspace(-1, 0, w).expand(3, t, h, w).clone()
    for i in range(t):
        clip[:, i, 10:16, 8 + i:14 + i] = 1.0
    return clip


def test_a_shift_moves_every_frame_of_a_clip_by_the_same_offset():
    aug = ClipAugment(AugmentConfig(shift=3), (32, 32))
    clip = _moving_clip()
    out = aug(clip[None], _gens(0))[0]
    assert not torch.equal(out, clip)
    pad = torch.nn.functional.pad(clip, (3, 3, 3, 3), mode="replicate")  # edge padding, [3, T, 38, 38]
    offsets = [(dy, dx) for dy in range(7) for dx in range(7)
               if torch.allclose(pad[:, 0, dy:dy + 32, dx:dx + 32], out[:, 0], atol=1e-6)]
    assert len(offsets) == 1  # frame 0 pins the offset ...
    dy, dx = offsets[0]
    assert (dy, dx) != (3, 3) and torch.allclose(pad[:, :, dy:dy + 32, dx:dx + 32], out, atol=1e-6)  # every frame


def test_colour_jitter_is_one_draw_per_clip_and_cameras_draw_apart():
    aug = ClipAugment(AugmentConfig(brightness=0.4, contrast=0.4, saturation=0.4, hue=0.1), (16, 16))
    frame = torch.rand(3, 1, 16, 16) * 2 - 1
    still = frame.expand(3, 4, 16, 16)
    two_cams = torch.cat([still, still], dim=-1)[None]  # [1, 3, T, 16, 32]: the same clip twice side by side
    out = aug(two_cams, _gens(1))[0]
    left, right = out[..., :16], out[..., 16:]
    assert all(torch.equal(left[:, 0], left[:, i]) for i in range(4))  # one draw for the whole clip
    assert not torch.allclose(left, still, atol=1e-3)  # it changed the colours
    assert not torch.allclose(left, right, atol=1e-3)  # the second camera drew its own


def test_the_batched_colour_ops_are_torchvisions():
    from torchvision.transforms.v2 import functional as TF

    from wamkit.runtime.data import augment as A

    g = torch.Generator().manual_seed(0)
    clips = torch.rand(6, 3, 3, 16, 16, generator=g)  # [N, T, 3, H, W]
    clips[0, :, :, :4] = clips[0, :, :1, :4]  # grey pixels (hue undefined), and ties between channels
    clips[1, :, 1] = clips[1, :, 0]
    f = torch.tensor([0.0, 0.6, 0.9, 1.0, 1.3, 1.4])
    shifts = torch.tensor([-0.5, -0.2, -0.01, 0.0, 0.1, 0.5])
    for ours, theirs, factors in [(A.brightness, TF.adjust_brightness, f), (A.contrast, TF.adjust_contrast, f),
                                  (A.saturation, TF.adjust_saturation, f), (A.hue, TF.adjust_hue, shifts)]:
        want = torch.stack([theirs(c, float(x)) for c, x in zip(clips, factors)])
        assert torch.allclose(ours(clips, factors), want, atol=2e-6), theirs.__name__


def test_a_sample_draws_from_its_own_stream():
    aug = ClipAugment(AugmentConfig(shift=4, brightness=0.3), (32, 32))
    video = torch.stack([_moving_clip(), _moving_clip()])
    a, b = aug(video, _gens(5, 6)), aug(video, _gens(5, 6))
    assert torch.equal(a, b)
    assert not torch.equal(a[0], a[1])  # two streams, two views of one clip
    assert torch.equal(aug(video[1:], _gens(6))[0], a[1])  # a sample's view does not depend on its batch
    with pytest.raises(ValueError, match="2 augmentation streams for a batch of 1"):
        aug(video[:1], _gens(1, 2))


def test_settings_that_cannot_hold_are_refused():
    with pytest.raises(ConfigError) as err:
        resolve("fast-wam", sets=["data.augment.shift=4", "data.cache_latents=true"])
    assert any(line.startswith("data: ") and "cache_latents: true keeps one encoding" in line for line in err.value.lines)
    with pytest.raises(ConfigError) as err:
        resolve("fast-wam", sets=["data.augment.shift=32", "data.image_size=[64, 64]"])
    assert any("augment.shift: 32 px must be less than half the image size (64, 64)" in line for line in err.value.lines)
    with pytest.raises(ConfigError) as err:
        resolve("fast-wam", sets=["data.augment.hue=0.7"])
    assert any(line.startswith("data.augment.hue:") for line in err.value.lines)
    cfg = resolve("mt-wam", sets=["data.augment.shift=4"])
    assert not caches_latents(cfg)  # the conv-vae would cache otherwise
    assert caches_latents(resolve("mt-wam"))


def test_an_augmented_run_trains_differently_and_resumes_exactly(tmp_path):
    data = write_tiny_dataset(tmp_path / "tiny", episodes=2, frames=20)
    aug = {"augment": {"shift": 2, "brightness": 0.3, "contrast": 0.3}}

    def cfg(**data_sets):
        overlay = run_overlay(tmp_path, data, steps=4, save_every=2, log_every=1)
        sets = [f"data.augment.{k}={v}" for k, v in data_sets.items()]
        return resolve("fast-wam", [overlay], sets)

    from wamkit.runtime.train.plot import read_metrics

    def losses(run):
        return [r["loss"] for r in read_metrics(run)]

    plain, augmented = tmp_path / "runs" / "plain", tmp_path / "runs" / "aug"
    Trainer(cfg(), plain, log=lambda m: None).train()
    Trainer(cfg(**aug["augment"]), augmented, log=lambda m: None).train()
    assert losses(plain) != losses(augmented)
    cut = tmp_path / "runs" / "cut"
    Trainer(cfg(**aug["augment"]), cut, log=lambda m: None).train(stop_after=2)
    Trainer(ck.read_run_config(cut), cut, resume=True, log=lambda m: None).train()
    assert losses(cut) == losses(augmented)
