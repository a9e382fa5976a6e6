"""wamkit-depth: contracts, discovery, preset, mask, a tiny model and a short real training run."""

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from wamkit_depth import FutureDepth, RenderedDepth, cell_depth

from wamkit.core.config.presets import preset_data, resolve
from wamkit.core.masks import groups_seen_by
from wamkit.core.plan import plan
from wamkit.testing import parametrize_with_contracts

WAMKIT = str(Path(sys.executable).with_name("wamkit"))
TINY = ["model.size=tiny", "model.backbone.init=random", "model.action_expert.init=random",
        "data.image_size=[64, 64]", "data.num_frames=17"]


def _drop(names):
    """``--set`` overrides removing these teachers and every target fed by them."""
    targets = preset_data("mt-wam-depth")["model"].get("targets", {})
    sets = [f"model.teachers.{n}=null" for n in names]
    return sets + [f"model.targets.{t}=null" for t, c in targets.items() if c and c.get("teacher") in names]


def _only_depth():
    """Overrides keeping only the depth teacher (and the flow targets): fast on the CPU."""
    return _drop([n for n in preset_data("mt-wam-depth")["model"].get("teachers", {}) if n != "depth"])


# ---------------------------------------------------------------- contracts and discovery


@parametrize_with_contracts(components=[RenderedDepth, FutureDepth])
def test_contracts(component, check):
    check(component)


def test_plugins_json_lists_the_plugin():
    out = subprocess.run([WAMKIT, "plugins", "--json"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    row = rows["depth"]
    assert row["module"] == "wamkit_depth" and row["loaded"] and not row["builtin"]
    assert row["components"] == {"target": ["future-depth"], "teacher": ["rendered-depth"], "preset": ["mt-wam-depth"]}


def test_check_preset_exits_0():
    def check(*sets):
        return subprocess.run([WAMKIT, "check", "--preset", "mt-wam-depth", *(a for s in sets for a in ("--set", s))],
                              capture_output=True, text=True, timeout=60)

    out = check()
    assert out.returncode == 0, out.stdout + out.stderr
    assert "motion (motion, λ=0.5), features (visual-features, λ=0.25), depth (future-depth, λ=0.1)" in out.stdout
    assert out.stdout.splitlines()[1].strip().endswith("motion=32, feature=32, depth=32")
    out = check(*_only_depth())  # the depth stream alone: the branch carries one stream
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.splitlines()[1].strip().endswith("action=16, depth=32")


def test_config_errors_name_the_field(capsys):
    from wamkit.cli import main

    sets = [*_only_depth(), "model.targets.depth.head_dim=30", "model.teachers.depth.min_depth=20"]
    assert main(["check", "--preset", "mt-wam-depth", *(a for s in sets for a in ("--set", s))]) == 2
    err = capsys.readouterr().err.splitlines()
    assert "model.targets.depth.head_dim: must be a multiple of 4 (the 2-D sine-cosine positions) (got 30)" in err
    assert "model.teachers.depth: min_depth 20.0 must be below max_depth 10.0" in err


def test_preset_resolves():
    cfg = resolve("mt-wam-depth")
    assert cfg.data.depth is True and cfg.model.branch.type == "dual-stream"
    assert cfg.model.teachers["depth"].type == "rendered-depth"
    t = cfg.model.targets["depth"]
    assert (t.type, t.teacher, t.weight, t.action_reads) == ("future-depth", "depth", 0.1, False)


# ---------------------------------------------------------------- mask


def test_depth_stream_sees_only_ref_branch_and_itself():
    asm = plan(resolve("mt-wam-depth", sets=TINY), encoders=False)
    mask, lay = asm.mask(), asm.layout
    assert lay.names[-3:] == ["motion", "feature", "depth"]
    assert groups_seen_by(mask, lay, "depth") == ["ref_branch", "depth"]
    assert lay["depth"].expert == "branch" and lay["depth"].layers == (3, 4)  # round(4 / 3) copied blocks
    assert "depth" not in groups_seen_by(mask, lay, "action")
    assert all("depth" not in groups_seen_by(mask, lay, g.name) for g in lay if g.name != "depth")
    assert "depth" not in lay.for_inference()  # training only: the actions do not read it

    asm = plan(resolve("mt-wam-depth", sets=[*TINY, "model.targets.depth.action_reads=true"]), encoders=False)
    assert "depth" in groups_seen_by(asm.mask(), asm.layout, "action") and "depth" in asm.layout.for_inference()


# ---------------------------------------------------------------- teacher and loss by hand


def test_teacher_cells_by_hand():
    frames = torch.full((1, 3, 1, 8, 8), 2.0)
    frames[:, 1, :, :4, :4] = 1.0          # frame 1: top-left quadrant at 1 m
    frames[:, 2, :, :, 4:] = 0.0           # frame 2: right half at 0 m (clamped to min_depth)
    frames[:, 2, 0, 0, 0] = float("nan")   # a hole counts as max_depth
    t = RenderedDepth(RenderedDepth.Config(grid=(2, 2)))
    d = t.extract(frames)["depth"]
    assert d.shape == (1, 2, 4, 1)
    assert d[0, 0, :, 0].tolist() == [1.0, 2.0, 2.0, 2.0]
    assert d[0, 1, :, 0].tolist() == pytest.approx([2.0 + 8.0 / 16, 0.01, 2.0, 0.01])
    med = RenderedDepth(RenderedDepth.Config(grid=(2, 2), reduce="median")).extract(frames)["depth"]
    assert med[0, 1, :, 0].tolist() == pytest.approx([2.0, 0.01, 2.0, 0.01])
    log = RenderedDepth(RenderedDepth.Config(grid=(2, 2), log=True)).extract(frames)["depth"]
    assert log[0, 0, :, 0].tolist() == pytest.approx([0.0, math.log(2)] + [math.log(2)] * 2)
    odd = torch.rand(3, 7, 5)  # cells of unequal size follow adaptive pooling's bins in both reduces
    assert torch.allclose(cell_depth(odd, (3, 2)), torch.nn.functional.adaptive_avg_pool2d(odd[:, None], (3, 2)).flatten(1))
    assert cell_depth(odd, (3, 2), "median").shape == (3, 6)


def test_loss_is_masked_by_frame_validity():
    from wamkit.testing import tiny_context

    t = FutureDepth(FutureDepth.Config(), tiny_context())
    target = torch.zeros(2, 2, 2, 64, 1)
    pred = torch.zeros_like(target)
    pred[:, :, 1] = 5.0                     # wrong only on the second future frame
    valid = torch.tensor([[True, False], [True, True]])
    out = t.loss(pred, {"depth.targets": target, "future.valid": valid})
    assert float(out.loss) == pytest.approx((0.0 + 2.5) / 2)  # sample 0 ignores its padded frame
    s = FutureDepth(FutureDepth.Config(loss="silog", silog_lambda=1.0), tiny_context())
    shifted = s.loss(target + 0.7, {"depth.targets": target, "future.valid": valid})
    assert float(shifted.loss) == pytest.approx(0.0, abs=1e-6)  # a global log-scale costs nothing at λ = 1


def test_teacher_shape_mismatch_names_the_fields():
    from wamkit.core.config.presets import ConfigError
    from wamkit.testing import tiny_context

    t = FutureDepth(FutureDepth.Config(), tiny_context())
    t.check_teacher("depth", RenderedDepth(RenderedDepth.Config()).outputs)
    with pytest.raises(ConfigError, match=r"model.teachers.depth: gives depth \(1, 64, 1\), target "
                                          r"model.targets.depth needs \(2, 64, 1\)"):
        t.check_teacher("depth", RenderedDepth(RenderedDepth.Config(horizon=1)).outputs)


# ---------------------------------------------------------------- a tiny model


def test_tiny_model_depth_loss_has_gradients():
    from wamkit.runtime.wam import WorldActionModel

    torch.manual_seed(0)
    model = WorldActionModel(resolve("mt-wam-depth", sets=[*TINY, *_only_depth()])).train()
    g, d = model.asm.geometry, model.config.model.dims
    gen = torch.Generator().manual_seed(0)
    b, p = 2, g.future_frames
    batch = {
        "latents": torch.randn(b, g.latent_channels, g.ref_frames + p, g.grid[0] * 2, g.grid[1] * 2, generator=gen),
        "latents_valid": torch.ones(b, p, dtype=torch.bool),
        "actions": torch.randn(b, g.action_horizon, g.action_dim, generator=gen),
        "actions_valid": torch.ones(b, g.action_horizon, dtype=torch.bool),
        "text": torch.randn(b, 5, d.text_dim, generator=gen),
        "proprio": torch.randn(b, g.proprio_dim, generator=gen),
        "depth.targets": 0.3 + 2 * torch.rand(b, g.cameras, p, 64, 1, generator=gen),
    }
    total, outs = model.losses(batch, torch.Generator().manual_seed(1))
    assert set(outs) == {"video", "action", "depth"}
    loss = outs["depth"].loss
    assert loss.ndim == 0 and math.isfinite(float(loss.detach()))
    loss.backward()
    head = model.target_heads["depth"]
    assert all(q.grad is not None and q.grad.abs().sum() > 0 for q in head.parameters())
    assert model.branch.streams == ("depth",)
    assert model.branch.stream_embeddings["depth"].grad.abs().sum() > 0
    assert model.branch.blocks[0].ffn.experts["depth"][0].weight.grad.abs().sum() > 0
    grads = [q.grad for q in model.action_expert.parameters()]
    assert all(g is None or not g.any() for g in grads)  # the actions do not read the stream


# ---------------------------------------------------------------- a short real training run

needs_sim = pytest.mark.skipif(importlib.util.find_spec("metaworld") is None or importlib.util.find_spec("mujoco") is None,
                               reason="needs the sim extra (metaworld, mujoco) to render the demo dataset's depth")


@pytest.fixture(scope="module")
def depth_demo(tmp_path_factory):
    from wamkit.runtime.data.demo import build_demo_dataset

    out = tmp_path_factory.mktemp("depth-demo") / "reach"
    return build_demo_dataset(out, tasks=("reach-v3",), episodes=2, image_size=(32, 32), depth=True, progress=False)


@needs_sim
@pytest.mark.slow
def test_train_mt_wam_depth_on_rendered_depth(tmp_path, depth_demo, monkeypatch):
    from wamkit.runtime.data.demo import REPO_ID
    from wamkit.runtime.train.pipeline import BatchEncoder, collate, open_dataset
    from wamkit.runtime.train.plot import read_metrics
    from wamkit.runtime.train.trainer import Trainer

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    overlay = {"model": {"size": "tiny", "dims": {"text_dim": 384}},
               "data": {"datasets": [{"root": str(depth_demo), "repo_id": REPO_ID}], "image_size": [32, 32],
                        "num_frames": 9, "video_stride": 2},
               "train": {"steps": 2, "batch_size": 2, "save_every": 2, "log_every": 1, "num_workers": 0,
                         "run_dir": str(tmp_path / "runs")}}
    path = tmp_path / "overlay.yaml"
    path.write_text(yaml.safe_dump(overlay))
    cfg = resolve("mt-wam-depth", [path], sets=_only_depth())
    assert cfg.data.depth and set(cfg.model.targets) == {"video", "action", "depth"}

    # the teacher's targets from the real depth frames: metres of the rendered scene
    ds, sources = open_dataset(cfg)
    tr = Trainer(cfg, tmp_path / "runs" / "depth", log=lambda m: None)
    enc: BatchEncoder = tr.encoder
    raw = collate([ds[0], ds[len(ds) - 1]])
    assert raw["depth"].shape == (2, 1, 5, 32, 64)
    entries = enc.teacher_targets(raw, sources)
    depth = entries["depth.targets"]
    assert depth.shape == (2, 2, 1, 64, 1)  # [B, cameras, P, G, 1]
    assert 0.01 < float(depth.min()) and float(depth.max()) <= 3.0 + 1e-3
    assert float(depth[:, 1].mean()) < float(depth[:, 0].mean())  # the wrist camera is closer to the table

    tr.train()
    rows = read_metrics(tmp_path / "runs" / "depth")
    assert [r["step"] for r in rows] == [1, 2]
    assert all("loss/depth" in r and math.isfinite(r["loss/depth"]) and r["loss/depth"] > 0 for r in rows)
    assert list((tmp_path / "cache" / "teachers").rglob("*"))  # the depth teacher's outputs were cached
