"""CoTracker3 teacher: official key layout, strict loading, the lk-tracker output contract,
pure functions against straightforward references, and a tiny MT-WAM training run."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml
from safetensors.torch import save_file

from wamkit.components.teachers.classic import LKTracker, grid_points
from wamkit.components.teachers.cotracker import CoTracker3Teacher
from wamkit.components.teachers.cotracker_net import (CoTracker3Dims, CoTracker3Offline, correlation, neighbourhood,
                                                      patch_offsets, points_on_grid, posenc, read_state_dict,
                                                      sample_points, sincos_embedding)
from wamkit.components.tiny_checkpoints import TINY_COTRACKER3, write_tiny_cotracker3
from wamkit.core.registry import registry
from wamkit.core.weights import CheckpointError


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """The tiny convs run ~50x slower with 2 OpenMP threads on a loaded 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return write_tiny_cotracker3(tmp_path_factory.mktemp("cotracker") / "tiny.pth")


def _config(path, **kw):
    base = dict(model_resolution=(32, 32), iterations=2, support_grid=2, **TINY_COTRACKER3)
    return CoTracker3Teacher.Config(checkpoint=str(path), **{**base, **kw})


def _smooth(b, t, size, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(b * t, 3, size, size, generator=g)
    return F.avg_pool2d(x, 3, 1, 1).reshape(b, t, 3, size, size)


# --------------------------------------------------------------------------- key layout and loading


def test_registered():
    assert registry().get("teacher", "cotracker3") is CoTracker3Teacher


def test_official_key_layout():
    """Default sizes give the module tree of facebookresearch/co-tracker's CoTrackerThreeOffline
    (window_len 60, as hubconf builds it for scaled_offline.pth): 188 tensors, 25.4 M parameters."""
    with torch.device("meta"):
        sd = CoTracker3Offline().state_dict()
    assert len(sd) == 188
    assert sum(v.numel() for k, v in sd.items() if k != "time_emb") == 25_385_700
    shapes = {
        "fnet.conv1.weight": (64, 3, 7, 7), "fnet.layer1.1.conv2.weight": (64, 64, 3, 3),
        "fnet.layer2.0.downsample.0.weight": (96, 64, 1, 1), "fnet.layer4.0.conv1.weight": (128, 128, 3, 3),
        "fnet.conv2.weight": (256, 416, 3, 3), "fnet.conv3.weight": (128, 256, 1, 1),
        "updateformer.input_transform.weight": (384, 1110), "updateformer.flow_head.weight": (2, 384),
        "updateformer.vis_conf_head.weight": (2, 384), "updateformer.virual_tracks": (1, 64, 1, 384),
        "updateformer.time_blocks.2.attn.to_q.weight": (384, 384),
        "updateformer.time_blocks.2.attn.to_kv.weight": (768, 384),
        "updateformer.space_virtual_blocks.0.mlp.fc1.weight": (1536, 384),
        "updateformer.space_point2virtual_blocks.1.norm_context.weight": (384,),
        "updateformer.space_virtual2point_blocks.2.cross_attn.to_out.bias": (384,),
        "corr_mlp.fc1.weight": (384, 2401), "corr_mlp.fc2.weight": (256, 384), "time_emb": (1, 60, 1110),
    }
    for k, shape in shapes.items():
        assert tuple(sd[k].shape) == shape, k
    assert not any("norm1" in k or "norm2" in k or "norm3" in k for k in sd)  # instance / plain layer norms
    assert CoTracker3Dims().input_dim == 1110


@pytest.mark.parametrize("name,nested", [("a.pth", False), ("b.pth", True), ("c.safetensors", False)])
def test_tiny_checkpoint_loads_in_every_format(tmp_path, ckpt, name, nested):
    path = write_tiny_cotracker3(tmp_path / name, nested=nested)
    state = read_state_dict(path)
    t = CoTracker3Teacher(_config(path))
    model_sd = t.model.state_dict()
    assert set(state) == set(model_sd)
    assert all(torch.equal(state[k], model_sd[k]) for k in state)
    ref = CoTracker3Teacher(_config(ckpt))  # same seed, other file: same weights and outputs
    frames = _smooth(1, 3, 32)
    a, b = t.extract(frames), ref.extract(frames)
    assert torch.equal(a["tracks"], b["tracks"]) and torch.equal(a["visible"], b["visible"])


def test_torch_load_is_weights_only(tmp_path):
    path = tmp_path / "evil.pth"
    torch.save({"model": {"x": torch.zeros(1)}, "extra": object()}, str(path))
    with pytest.raises(CheckpointError, match="holds objects other than tensors, which wamkit does not unpickle"):
        read_state_dict(path)


def _edited(tmp_path, ckpt, edit):
    state = torch.load(str(ckpt), weights_only=True)
    edit(state)
    path = tmp_path / "edited.safetensors"
    save_file({k: v.contiguous() for k, v in state.items()}, str(path))
    return path


@pytest.mark.parametrize("edit,match", [
    (lambda s: s.pop("corr_mlp.fc2.bias"), r"missing 1 key\(s\): corr_mlp.fc2.bias"),
    (lambda s: s.__setitem__("updateformer.extra.weight", torch.zeros(2)), r"unexpected 1 key\(s\): updateformer.extra"),
    (lambda s: s.__setitem__("fnet.conv3.weight", torch.zeros(3, 32, 1, 1)),
     r"shape of fnet.conv3.weight: checkpoint \(3, 32, 1, 1\), model \(16, 32, 1, 1\)"),
])
def test_strict_load_names_the_bad_key(tmp_path, ckpt, edit, match):
    with pytest.raises(CheckpointError, match=match):
        CoTracker3Teacher(_config(_edited(tmp_path, ckpt, edit)))


def test_sizes_not_matching_the_checkpoint_are_named(ckpt):
    with pytest.raises(CheckpointError, match=r"(?s)updateformer.input_transform.weight.*size fields must match"):
        CoTracker3Teacher(_config(ckpt, corr_dim=12))
    with pytest.raises(CheckpointError, match=r"shape of time_emb: checkpoint \(1, 8, 118\), model \(1, 16, 118\)"):
        CoTracker3Teacher(_config(ckpt, window_len=16))


def test_wrong_checkpoint_path_names_the_field(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"teacher 'cotracker3': `checkpoint` .*nope.pth.* does not exist"):
        CoTracker3Teacher(_config(tmp_path / "nope.pth"))
    with pytest.raises(FileNotFoundError, match="`checkpoint` .* is a folder"):
        CoTracker3Teacher(_config(tmp_path))


@pytest.mark.parametrize("field,value", [("model_resolution", (30, 32)), ("model_resolution", (16, 16)),
                                         ("latent_dim", 18), ("num_heads", 3), ("grid", (0, 4))])
def test_config_rejects_bad_sizes(ckpt, field, value):
    with pytest.raises(ValueError, match=field):
        _config(ckpt, **{field: value})


# --------------------------------------------------------------------------- the output contract


@pytest.mark.parametrize("size,p,grid", [(32, 2, (8, 8)), (48, 1, (4, 6)), (24, 3, (3, 3))])
def test_outputs_match_lk_tracker(ckpt, size, p, grid):
    t = CoTracker3Teacher.build(_config(ckpt, grid=grid, horizon=p), None)
    lk = LKTracker(LKTracker.Config(grid=grid, horizon=p, image_size=(size, size)))
    assert t.outputs == lk.outputs == {"tracks": (p, grid[0] * grid[1], 2), "visible": (p, grid[0] * grid[1])}
    frames = _smooth(2, 1 + p, size)
    out, ref = t.extract(frames), lk.extract(frames)
    assert set(out) == set(ref)
    for k in out:
        assert out[k].shape == ref[k].shape and out[k].dtype == ref[k].dtype, k
    assert torch.isfinite(out["tracks"]).all()
    assert not any(q.requires_grad for q in t.parameters()) and not t.training


def test_static_video_stays_finite_and_is_deterministic(ckpt):
    t = CoTracker3Teacher(_config(ckpt, iterations=6))
    frame = _smooth(1, 1, 32, seed=3)
    static = frame.expand(2, 3, 3, 32, 32).contiguous()
    out = t.extract(static)
    assert torch.isfinite(out["tracks"]).all() and float(out["tracks"].abs().max()) < 32
    torch.testing.assert_close(out["tracks"][0], out["tracks"][1], rtol=0, atol=1e-5)  # same clip, same answer
    again = t.extract(static.clone())
    assert torch.equal(out["tracks"], again["tracks"]) and torch.equal(out["visible"], again["visible"])


def test_clips_of_a_batch_are_independent(ckpt):
    t = CoTracker3Teacher(_config(ckpt))
    frames = _smooth(3, 3, 32, seed=4)
    batch = t.extract(frames)["tracks"]
    alone = t.extract(frames[1:2])["tracks"]
    torch.testing.assert_close(batch[1:2], alone, rtol=0, atol=1e-5)


def test_bad_frames_and_too_fine_grid_are_rejected(ckpt):
    t = CoTracker3Teacher(_config(ckpt))
    with pytest.raises(ValueError, match="at least one future frame"):
        t.extract(torch.rand(1, 1, 3, 32, 32))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        t.extract(torch.rand(1, 2, 3, 32, 32) * 255)
    with pytest.raises(ValueError, match="`grid` .* finer than the frames"):
        t.extract(torch.rand(1, 2, 3, 6, 6))


class _FakeNet(torch.nn.Module):
    """Stands in for the network: every query moves by ``shift`` model pixels per frame."""

    def __init__(self, real, shift, vis, conf):
        super().__init__()
        self.time_emb = real.time_emb
        self.shift, self.vis, self.conf = torch.tensor(shift), vis, conf
        self.seen = {}

    def forward(self, video, queries, iters):
        b, t, _, h, w = video.shape
        self.seen.update(video=video, queries=queries, iters=iters)
        k = torch.arange(t, dtype=torch.float32)[None, :, None, None]
        coords = queries[:, None] + k * self.shift
        n = queries.shape[1]
        return coords, torch.full((b, t, n), self.vis), torch.full((b, t, n), self.conf)


@pytest.mark.parametrize("vis,conf,use_conf,thr,visible", [
    (0.8, 0.8, True, 0.6, True), (0.7, 0.8, True, 0.6, False),
    (0.8, 0.1, False, 0.6, True), (0.8, 1.0, False, 0.9, False),
])
def test_coordinate_mapping_and_visibility_rule(ckpt, vis, conf, use_conf, thr, visible):
    """Queries go to the model image by (size_model - 1) / (size_in - 1) and tracks come back by its inverse."""
    t = CoTracker3Teacher(_config(ckpt, model_resolution=(96, 128), grid=(4, 4), support_grid=3, iterations=5,
                                  use_confidence=use_conf, visibility_threshold=thr))
    fake = _FakeNet(t.model, (12.0, -8.0), vis, conf)
    t.model = fake
    h, w = 24, 40
    out = t.extract(_smooth(1, 3, 40)[..., :h, :])
    assert fake.seen["video"].shape == (1, 3, 3, 96, 128) and fake.seen["iters"] == 5
    q = fake.seen["queries"][0]
    assert q.shape == (16 + 9, 2)
    pts = torch.from_numpy(grid_points((4, 4), (h, w)))
    torch.testing.assert_close(q[:16], pts * torch.tensor([127 / 39, 95 / 23]))
    torch.testing.assert_close(q[16:], points_on_grid(3, (96, 128)))
    per_frame = torch.tensor([12.0 * 39 / 127, -8.0 * 23 / 95])
    for k in range(2):
        torch.testing.assert_close(out["tracks"][0, k], per_frame.expand(16, 2) * (k + 1))
    pos = pts + 2 * per_frame
    inside = (pos[:, 0] <= w - 1) & (pos[:, 1] >= 0)
    assert int(inside.sum()) == 9  # the right column and the top row leave the frame
    assert torch.equal(out["visible"][0, 1], inside & visible)


# --------------------------------------------------------------------------- pure functions


def _bilinear_ref(img: np.ndarray, x: float, y: float) -> np.ndarray:
    """img [C, H, W]; pixel centres at integers; coordinates clamped to the border."""
    _, h, w = img.shape
    x, y = min(max(x, 0.0), w - 1.0), min(max(y, 0.0), h - 1.0)
    x0, y0 = int(math.floor(x)), int(math.floor(y))
    x1, y1 = min(x0 + 1, w - 1), min(y0 + 1, h - 1)
    ax, ay = x - x0, y - y0
    return ((1 - ax) * (1 - ay) * img[:, y0, x0] + ax * (1 - ay) * img[:, y0, x1]
            + (1 - ax) * ay * img[:, y1, x0] + ax * ay * img[:, y1, x1])


def test_sample_points_matches_a_loop_reference():
    g = torch.Generator().manual_seed(0)
    fmap = torch.randn(2, 5, 7, 9, generator=g, dtype=torch.float64)
    pts = torch.rand(2, 40, 2, generator=g, dtype=torch.float64) * torch.tensor([12.0, 10.0]) - 1.5  # some outside
    pts[0, :3] = torch.tensor([[0.0, 0.0], [8.0, 6.0], [3.0, 2.0]], dtype=torch.float64)  # corners, a pixel centre
    out = sample_points(fmap, pts)
    ref = np.stack([[_bilinear_ref(fmap[n].numpy(), *pts[n, m].tolist()) for m in range(40)] for n in range(2)])
    np.testing.assert_allclose(out.numpy(), ref, rtol=0, atol=1e-12)
    torch.testing.assert_close(out[0, 2], fmap[0, :, 2, 3])


def test_patch_offsets_order_and_neighbourhood():
    off = patch_offsets(1)
    assert off.tolist() == [[-1, -1], [-1, 0], [-1, 1], [0, -1], [0, 0], [0, 1], [1, -1], [1, 0], [1, 1]]
    fmap = torch.arange(2 * 6 * 8, dtype=torch.float64).reshape(1, 2, 6, 8)
    out = neighbourhood(fmap, torch.tensor([[[3.0, 2.0], [5.25, 4.5]]], dtype=torch.float64), radius=1)
    assert out.shape == (1, 2, 9, 2)
    for a in range(3):
        for b in range(3):
            torch.testing.assert_close(out[0, 0, a * 3 + b], fmap[0, :, 2 + b - 1, 3 + a - 1])  # x on the first axis
            want = _bilinear_ref(fmap[0].numpy(), 5.25 + a - 1, 4.5 + b - 1)
            np.testing.assert_allclose(out[0, 1, a * 3 + b].numpy(), want, atol=1e-12)


def test_correlation_matches_einsum_and_loops():
    g = torch.Generator().manual_seed(1)
    feats = torch.randn(2, 3, 4, 9, 5, generator=g, dtype=torch.float64)
    support = torch.randn(2, 4, 9, 5, generator=g, dtype=torch.float64)
    out = correlation(feats, support)
    assert out.shape == (2, 3, 4, 81)
    ref = torch.einsum("btnic,bnjc->btnij", feats, support).reshape(2, 3, 4, 81)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-12)
    assert math.isclose(float(out[1, 2, 3, 4 * 9 + 7]), float((feats[1, 2, 3, 4] * support[1, 3, 7]).sum()),
                        abs_tol=1e-12)


def test_posenc_and_sincos_embedding_formulas():
    x = torch.tensor([[0.3, -0.2, 0.05, 1.0]], dtype=torch.float64)
    out = posenc(x, degrees=3)
    assert out.shape == (1, 4 + 2 * 3 * 4)
    ref = [*x[0].tolist()]
    ref += [math.sin(2 ** k * v) for k in range(3) for v in x[0].tolist()]
    ref += [math.cos(2 ** k * v) for k in range(3) for v in x[0].tolist()]
    np.testing.assert_allclose(out[0].numpy(), ref, atol=1e-12)
    emb = sincos_embedding(6, torch.arange(4))
    ref = [[math.sin(p / 10000 ** (i / 3)) for i in range(3)] + [math.cos(p / 10000 ** (i / 3)) for i in range(3)]
           for p in range(4)]
    np.testing.assert_allclose(emb.numpy(), ref, atol=1e-6)


def test_support_grid_points():
    pts = points_on_grid(3, (384, 512))
    m = 512 / 64
    xs, ys = [m, 256, 512 - m], [m, 192, 384 - m]
    torch.testing.assert_close(pts, torch.tensor([[x, y] for y in ys for x in xs]))
    assert points_on_grid(1, (40, 60)).tolist() == [[30.0, 20.0]]


def test_time_embedding_is_stored_and_resampled(ckpt):
    t = CoTracker3Teacher(_config(ckpt))
    m = t.model
    assert m.time_embedding(8) is m.time_emb
    torch.testing.assert_close(m.time_emb[0], sincos_embedding(m.dims.input_dim, torch.arange(8)))
    three = m.time_embedding(3)
    assert three.shape == (1, 3, m.dims.input_dim)
    # linear resampling (align_corners=False): output frame j reads input position (j + 0.5) * 8/3 - 0.5
    pos = (1 + 0.5) * 8 / 3 - 0.5
    lo = int(pos)
    torch.testing.assert_close(three[0, 1], m.time_emb[0, lo] * (lo + 1 - pos) + m.time_emb[0, lo + 1] * (pos - lo))


# --------------------------------------------------------------------------- in training


def test_mtwam_trains_two_steps_with_cotracker3(tmp_path, ckpt, monkeypatch):
    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.plot import read_metrics
    from wamkit.runtime.train.trainer import Trainer
    from wamkit.testing.datasets import write_tiny_dataset

    data = write_tiny_dataset(tmp_path / "data", episodes=2, frames=20)
    tracker = {"type": "cotracker3", "checkpoint": str(ckpt), "horizon": 1, "grid": [8, 8],
               "model_resolution": [32, 32], "iterations": 2, "support_grid": 2,
               "visibility_threshold": 0.1, **TINY_COTRACKER3}  # random weights: sigma(vis)*sigma(conf) ~ 0.25
    cfg = {"model": {"size": "tiny", "dims": {"text_dim": 384}, "teachers": {"tracker": tracker}},
           "data": {"datasets": [{"root": str(data), "repo_id": "test/tiny"}], "image_size": [32, 32],
                    "num_frames": 9, "video_stride": 2, "cache_teachers": False},
           "train": {"steps": 2, "batch_size": 2, "save_every": 2, "log_every": 1, "num_workers": 0,
                     "run_dir": str(tmp_path / "runs")}}
    (tmp_path / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    config = resolve("mt-wam", [tmp_path / "cfg.yaml"])
    seen = []
    extract = CoTracker3Teacher.extract

    def spy(self, frames):
        out = extract(self, frames)
        seen.append((tuple(frames.shape), {k: tuple(v.shape) for k, v in out.items()}))
        return out

    monkeypatch.setattr(CoTracker3Teacher, "extract", spy)
    trainer = Trainer(config, tmp_path / "runs" / "r", log=lambda m: None)
    assert isinstance(trainer.encoder.teachers["tracker"], CoTracker3Teacher)
    trainer.train()
    # per step, one call per 32x32 camera: f0 and one future frame
    assert len(seen) == 2 * 2
    assert all(s == ((2, 2, 3, 32, 32), {"tracks": (2, 1, 64, 2), "visible": (2, 1, 64)}) for s in seen)
    rows = read_metrics(tmp_path / "runs" / "r")
    assert rows[-1]["step"] == 2
    assert all(math.isfinite(r["loss/motion"]) and r["loss/motion"] > 0 for r in rows)
