"""The world model can learn: the video prediction parameterisation, geometry from the
component configs, the data-fitted conv VAE (fit, cache, strict load), complete size
profiles, and `wamkit imagine` — through the paths training and inference really call."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from model_helpers import run_overlay, tiny_batch, tiny_model

from wamkit.core.config.presets import ConfigError, resolve
from wamkit.testing.datasets import write_tiny_dataset

ZERO_HEAD = ["model.backbone.init=wan"]  # Wan init zeroes the video head


def _zero_head_model(predict, preset="fast-wam", *sets):
    return tiny_model(preset, *ZERO_HEAD, f"model.targets.video.predict={predict}", *sets, perturb=False)


# --------------------------------------------------------------------------- parameterisation


@pytest.mark.parametrize("predict", ["velocity", "x0", "residual"])
def test_zero_head_losses_equal_their_baselines(predict):
    """A zero head predicts v = 0, x0 = 0 or x0 = reference: the video loss is exactly that
    baseline's velocity MSE, computed here by hand from the same noise."""
    model = _zero_head_model(predict, "fast-wam", "model.targets.video.time_weighting=false")
    batch = tiny_batch(model, batch_size=3)
    from wamkit.core.flow import SampleNoise

    _, outs = model.losses(batch, SampleNoise([1, 2, 3]))
    g = model.asm.geometry
    lat = batch["latents"]
    ref, fut = lat[:, :, :g.ref_frames], lat[:, :, g.ref_frames:]
    noise = SampleNoise([1, 2, 3])  # replay the draws of losses(): sigma_v, sigma_a, eps_v
    sig = model.video_flow.sample_sigma(3, noise)
    model.action_flow.sample_sigma(3, noise)
    eps = noise.randn(tuple(fut.shape[1:]))
    x = model.video_flow.add_noise(fut, eps, sig)
    s = sig.clamp_min(0.05).view(-1, 1, 1, 1, 1)
    pred = {"velocity": torch.zeros_like(fut), "x0": x / s, "residual": (x - ref[:, :, -1:]) / s}[predict]
    target = eps - fut if predict == "velocity" else (x - fut) / s  # x0 heads: the target is clamped alike
    want = ((pred - target) ** 2).mean()
    torch.testing.assert_close(outs["video"].loss, want, rtol=1e-5, atol=1e-6)
    if predict != "velocity":  # = |x̂0 − x0|² / max(σ, σ_min)²: a perfect x̂0 would score 0 at every σ
        x0_hat = {"x0": torch.zeros_like(fut), "residual": ref[:, :, -1:].expand_as(fut)}[predict]
        torch.testing.assert_close(want, ((x0_hat - fut) ** 2 / s**2).mean(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("predict", ["velocity", "x0", "residual"])
def test_an_x0_space_loss_is_the_clean_sample_error_of_every_head(predict):
    """``loss_space: x0`` measures |x̂0 − x0|² whatever the head predicts: for a zero head that is the
    error of its implied clean sample (x_σ, 0 or the reference), computed here by hand, with no
    1/σ² weight on small σ."""
    model = _zero_head_model(predict, "fast-wam", "model.targets.video.time_weighting=false",
                             "model.targets.video.loss_space=x0")
    batch = tiny_batch(model, batch_size=3)
    from wamkit.core.flow import SampleNoise

    _, outs = model.losses(batch, SampleNoise([1, 2, 3]))
    g = model.asm.geometry
    ref, fut = batch["latents"][:, :, :g.ref_frames], batch["latents"][:, :, g.ref_frames:]
    noise = SampleNoise([1, 2, 3])
    sig = model.video_flow.sample_sigma(3, noise)
    model.action_flow.sample_sigma(3, noise)
    x = model.video_flow.add_noise(fut, noise.randn(tuple(fut.shape[1:])), sig)
    x0_hat = {"velocity": x, "x0": torch.zeros_like(fut), "residual": ref[:, :, -1:].expand_as(fut)}[predict]
    torch.testing.assert_close(outs["video"].loss, ((x0_hat - fut) ** 2).mean(), rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match="loss_space.*velocity.*x0"):
        resolve("fast-wam", sets=["model.targets.video.loss_space=pixels"])


@pytest.mark.parametrize("preset", ["fast-wam", "fast-wam-joint", "fast-wam-idm"])
def test_action_x0_head_is_converted_in_every_sampler(preset):
    """A zero action head under predict x0 means x̂0 = 0: cached, joint and two-stage sampling
    must all contract the chunk onto 0 — a sampler that skipped the conversion would not."""
    model = tiny_model(preset, "model.targets.action.predict=x0", "model.targets.video.predict=residual")
    with torch.no_grad():
        model.action_expert.head.weight.zero_()
        model.action_expert.head.bias.zero_()
    batch = tiny_batch(model)
    ref = batch["latents"][:, :, :model.asm.geometry.ref_frames]
    a = model.sample_actions(ref, batch["text"], batch["proprio"], steps=5, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, torch.zeros_like(a), rtol=0, atol=1e-5)


def test_residual_imagination_from_a_zero_head_is_the_reference():
    """Euler on v = (x - ref)/σ contracts onto the reference: the sampler and the conversion agree."""
    model = _zero_head_model("residual")
    batch = tiny_batch(model)
    g = model.asm.geometry
    ref = batch["latents"][:, :, :g.ref_frames]
    video, _ = model.sample_video(ref, batch["text"], batch["proprio"], steps=6, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(video, ref[:, :, -1:].expand_as(video), rtol=0, atol=1e-5)
    x0_model = _zero_head_model("x0")
    video, _ = x0_model.sample_video(ref, batch["text"], batch["proprio"], steps=6)
    torch.testing.assert_close(video, torch.zeros_like(video), rtol=0, atol=1e-5)


@pytest.mark.parametrize("preset", ["fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"])
@pytest.mark.parametrize("predict", ["x0", "residual"])
def test_every_inference_mode_runs_with_x0_parameterisations(preset, predict):
    model = tiny_model(preset, f"model.targets.video.predict={predict}", "model.targets.action.predict=x0")
    batch = tiny_batch(model)
    ref = batch["latents"][:, :, :model.asm.geometry.ref_frames]
    a = model.sample_actions(ref, batch["text"], batch["proprio"], steps=3, generator=torch.Generator().manual_seed(0))
    b = model.sample_actions(ref, batch["text"], batch["proprio"], steps=3, generator=torch.Generator().manual_seed(0))
    assert torch.isfinite(a).all() and torch.equal(a, b)
    for mode in ("world", "joint"):
        video, actions = model.sample_video(ref, batch["text"], batch["proprio"], steps=3, mode=mode)
        assert torch.isfinite(video).all() and video.shape[2] == model.asm.geometry.future_frames
        assert (actions is not None) == (mode == "joint")


def test_parameterisation_changes_the_velocity_but_not_the_loss_plumbing():
    """The same weights give different video velocities under velocity / x0 / residual."""
    vel = tiny_model("fast-wam", "model.targets.video.predict=velocity")
    res = tiny_model("fast-wam", "model.targets.video.predict=residual")
    res.load_state_dict(vel.state_dict())
    batch = tiny_batch(vel)
    g = vel.asm.geometry
    lat = batch["latents"]
    ref, fut = lat[:, :, :g.ref_frames], lat[:, :, g.ref_frames:]
    t = torch.full((lat.shape[0],), 500.0)
    ctx = vel.context(batch["text"], batch["proprio"])
    act = batch["actions"]
    v1, a1 = vel.velocities_full(ref, fut, t, act, t, ctx)
    v2, a2 = res.velocities_full(ref, fut, t, act, t, ctx)
    torch.testing.assert_close(a1, a2)  # the action head is unchanged
    torch.testing.assert_close(v2, (fut - (v1 + ref)) / 0.5)  # raw head output reinterpreted as residual


# --------------------------------------------------------------------------- codec geometry, conv-vae


def test_conv_vae_geometry_is_declared_by_its_config():
    from wamkit.core.plan import geometry

    cfg = resolve("fast-wam", sets=["model.latent_codec={type: conv-vae, channels: 8, spatial_factor: 16}"])
    g = geometry(cfg)
    assert (g.latent_channels, g.grid) == (8, (2, 4))
    with pytest.raises(ConfigError, match=r"model.latent_codec.*spatial_factor: must be a power of 2"):
        resolve("fast-wam", sets=["model.latent_codec={type: conv-vae, spatial_factor: 12}"])
    with pytest.raises(ConfigError, match=r"model.latent_codec.*fit.crop \(32\) must be a multiple of spatial_factor \(64\)"):
        resolve("fast-wam", sets=["model.latent_codec={type: conv-vae, spatial_factor: 64}"])
    from wamkit.components.codecs.conv_vae import ConvVAE

    odd = ConvVAE(ConvVAE.Config(width=12), untrained=True)  # any width builds (norm groups divide it)
    assert odd.encode(torch.zeros(1, 3, 5, 16, 16)).shape == (1, 16, 2, 2, 2)


def _fitted(tmp_path, **fit):
    from wamkit.components.codecs.conv_vae import ConvVAE, FitConfig
    from wamkit.components.codecs.conv_vae import fit_conv_vae, save_codec

    cfg = ConvVAE.Config(channels=4, width=8, fit=FitConfig(**{"steps": 150, "batch_size": 8, "crop": 16, "lr": 5e-3, **fit}))
    g = torch.Generator().manual_seed(0)
    coarse = torch.rand(6, 3, 4, 4, generator=g) * 2 - 1  # smooth, slowly fading frames: compressible
    frames = torch.nn.functional.interpolate(coarse, size=(32, 32), mode="bilinear", align_corners=False)
    video = torch.stack([frames * (1 - 0.1 * t) for t in range(5)], dim=2)
    codec, report = fit_conv_vae(cfg, video, log=lambda m: None, holdout=video[:2])
    return cfg, codec, report, video, save_codec(codec, tmp_path / "codec.safetensors")


def test_conv_vae_fit_learns_and_round_trips_through_a_strict_load(tmp_path):
    from wamkit.components.codecs.conv_vae import ConvVAE
    from wamkit.components.codecs.conv_vae import psnr

    cfg, codec, report, video, path = _fitted(tmp_path)
    untrained = ConvVAE(cfg, untrained=True)
    assert report["psnr_train"] > psnr(untrained.decode(untrained.encode(video)), video) + 3
    lat = codec.encode(video)
    assert lat.shape == (6, 4, 2, 4, 4)
    per_channel = lat.permute(1, 0, 2, 3, 4).reshape(4, -1)
    assert per_channel.mean(1).abs().max() < 0.3 and (per_channel.std(1) - 1).abs().max() < 0.3  # normalised
    assert codec.decode(lat).shape == video.shape
    loaded = ConvVAE(cfg.model_copy(update={"weights": str(path)}))
    assert torch.equal(loaded.encode(video), lat)
    other = cfg.model_copy(update={"channels": 8, "weights": str(path)})
    with pytest.raises(Exception, match="shape|size"):
        ConvVAE(other)
    with pytest.raises(FileNotFoundError, match="model.latent_codec.weights"):
        ConvVAE(cfg.model_copy(update={"weights": str(tmp_path / "nope.safetensors")}))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("wm-data") / "tiny", episodes=3, frames=20)


def _overlay(tmp_path, dataset, model=None, **train):
    return run_overlay(tmp_path, dataset, model, **{"steps": 2, "batch_size": 2, "save_every": 2, "log_every": 1, **train})


TINY_VAE = {"latent_codec": {"type": "conv-vae", "channels": 4, "width": 8,
                             "fit": {"steps": 20, "batch_size": 4, "crop": 16, "windows": 12, "holdout_every": 3}}}


def test_training_fits_the_codec_once_caches_it_and_the_run_owns_a_copy(tmp_path, dataset, monkeypatch):
    from wamkit.runtime.codec_cache import dataset_fingerprint
    from wamkit.runtime.train import checkpoint as ck
    from wamkit.runtime.train.trainer import Trainer

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, TINY_VAE)])
    logs: list[str] = []
    t = Trainer(cfg, tmp_path / "runs" / "a", log=logs.append)
    assert any("fitting on the training data" in m for m in logs)
    t.train()
    run_cfg = yaml.safe_load((tmp_path / "runs" / "a" / "config.yaml").read_text())["config"]
    assert run_cfg["model"]["latent_codec"]["weights"] == ck.CODEC_FILE  # relative to the run folder
    assert (tmp_path / "runs" / "a" / ck.CODEC_FILE).is_file()
    logs.clear()
    Trainer(cfg, tmp_path / "runs" / "b", log=logs.append)
    assert any("fitted weights from the cache" in m for m in logs) and not any("fitting" in m for m in logs)
    moved = tmp_path / "moved"
    (tmp_path / "runs" / "a").rename(moved)  # the run folder can move: its codec travels with it
    from wamkit.runtime.eval.policy import WamPolicy

    assert WamPolicy(moved).codec.channels == 4
    alone = tmp_path / "alone"  # one checkpoint folder, copied out on its own: config, weights, codec
    shutil.copytree(moved / "checkpoints" / (moved / "last").read_text().strip(), alone)
    shutil.rmtree(moved)
    assert sorted(p.name for p in alone.iterdir()) == ["checksums.json", "codec.safetensors", "config.yaml", "model.safetensors",
                                                       "normalization.json", "optimizer.safetensors", "trainer.json"]
    assert WamPolicy(alone).codec.channels == 4
    fp = dataset_fingerprint(dataset)
    info = dataset / "meta" / "info.json"
    info.write_text(info.read_text() + " ")
    try:
        assert dataset_fingerprint(dataset) != fp  # changed content, new key
    finally:
        info.write_text(info.read_text()[:-1])


def test_codec_factor_from_the_config_trains(tmp_path, dataset):
    """The issue's repro: a non-default spatial factor used to pass check and crash training."""
    from wamkit.runtime.train.trainer import Trainer

    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, {"latent_codec": {"type": "space-to-depth", "spatial_factor": 4}})])
    last = Trainer(cfg, tmp_path / "runs" / "s4", log=lambda m: None).train()
    assert last["step"] == 2 and last["loss/video"] == last["loss/video"]


def _cli(*args, env=None):
    import os

    return subprocess.run([sys.executable, "-m", "wamkit", *args], capture_output=True, text=True,
                          env={**os.environ, **(env or {})}, timeout=600)


def test_codec_train_cli_reports_and_then_reuses(tmp_path, dataset):
    env = {"WAMKIT_CACHE": str(tmp_path / "cache")}
    cfg = _overlay(tmp_path, dataset, TINY_VAE)
    first = _cli("codec", "train", "--config", str(cfg), env=env)
    assert first.returncode == 0, first.stderr
    assert "psnr_holdout" in first.stdout and "encode_windows_per_s" in first.stdout
    second = _cli("codec", "train", "--config", str(cfg), env=env)
    assert second.returncode == 0 and "from the cache" in second.stderr
    assert second.stdout.splitlines()[0] == first.stdout.splitlines()[0]
    wrong = _cli("codec", "train", "--config", str(_overlay(tmp_path, dataset)), env=env)
    assert wrong.returncode == 2 and "has nothing to fit" in wrong.stderr


# --------------------------------------------------------------------------- size profiles


def test_paper_profile_sets_its_components_and_check_validates_them(tmp_path):
    cfg = resolve("mt-wam", sets=["model.size=paper", "model.latent_codec.path=/x", "model.text_encoder.path=/y"])
    m = cfg.model
    assert (m.latent_codec.type, m.text_encoder.type, m.dims.text_dim) == ("wan22-vae", "umt5", 4096)
    assert (m.targets["motion"].head_dim, m.targets["features"].head_heads) == (512, 16)
    cpu = resolve("mt-wam")
    assert (cpu.model.latent_codec.type, cpu.model.text_encoder.type, cpu.model.targets["motion"].head_dim) == (
        "conv-vae", "minilm", 64)
    explicit = resolve("mt-wam", sets=["model.size=paper", "model.latent_codec={type: space-to-depth}",
                                       "model.text_encoder.path=/y", "model.targets.motion.head_dim=128"])
    assert explicit.model.latent_codec.type == "space-to-depth" and explicit.model.targets["motion"].head_dim == 128
    r = _cli("check", "--preset", "mt-wam", "--set", "model.size=paper")
    assert r.returncode == 2 and "model.latent_codec.wan22-vae.path" in r.stderr
    r = _cli("check", "--preset", "mt-wam", "--set", "model.size=paper", "--set", f"model.latent_codec.path={tmp_path}/vae",
             "--set", f"model.text_encoder.path={tmp_path}/t5")
    assert r.returncode == 2
    assert "model.latent_codec.path: " in r.stderr and "does not exist" in r.stderr
    assert "model.text_encoder.path: " in r.stderr
    r = _cli("check", "--preset", "mt-wam", "--set", "model.text_encoder={type: minilm}", "--set", "model.dims.text_dim=4096")
    assert r.returncode == 2 and "model.dims.text_dim: 4096" in r.stderr


def test_paper_profile_with_real_local_folders_checks_ok(tmp_path):
    from wamkit.components.tiny_checkpoints import write_tiny_umt5, write_tiny_wan_vae

    vae, t5 = write_tiny_wan_vae(tmp_path / "vae"), write_tiny_umt5(tmp_path / "t5")
    r = _cli("check", "--preset", "mt-wam", "--set", "model.size=paper", "--set", f"model.latent_codec.path={vae}",
             "--set", f"model.text_encoder.path={t5}", "--set", "model.dims.text_dim=" + str(
                 json.loads((Path(t5) / "config.json").read_text())["d_model"]))
    assert r.returncode == 0, r.stderr
    assert "size paper" in r.stdout


# --------------------------------------------------------------------------- imagine


@pytest.fixture(scope="module")
def tiny_run(dataset, tmp_path_factory):
    from wamkit.runtime.train.trainer import Trainer

    tmp = tmp_path_factory.mktemp("wm-run")
    cfg = resolve("fast-wam", [_overlay(tmp, dataset, steps=4, save_every=2, lr=5e-3, warmup_frac=0.0)])
    Trainer(cfg, tmp / "runs" / "tiny", log=lambda m: None).train()
    return tmp / "runs" / "tiny"


def test_imagine_writes_the_models_sample_not_the_data(tiny_run, tmp_path):
    from wamkit.runtime.imagine import imagine

    def frames(out):
        import cv2

        return {p.name: cv2.imread(str(p)) for p in sorted(out.glob("*.png"))}

    a = imagine(tiny_run, tmp_path / "a", clips=2, split="train", seed=0, steps=3, log=lambda m: None)
    b = imagine(tiny_run, tmp_path / "b", clips=2, split="train", seed=0, steps=3, log=lambda m: None)
    c = imagine(tiny_run, tmp_path / "c", clips=2, split="train", seed=1, steps=3, log=lambda m: None)
    early = sorted((tiny_run / "checkpoints").iterdir())[0]
    imagine(tiny_run, tmp_path / "d", clips=2, split="train", seed=0, steps=3, checkpoint=early, log=lambda m: None)
    fa, fb, fc, fd = (frames(tmp_path / x) for x in "abcd")
    assert fa.keys() == {"clip-000.png", "clip-001.png"} and all((tmp_path / "a" / f"clip-00{i}.mp4").stat().st_size > 0
                                                                  for i in range(2))
    h = fa["clip-000.png"].shape[0] // 2
    assert all((fa[k] == fb[k]).all() for k in fa)                       # deterministic under the seed
    assert any((fa[k][:h] != fc[k][:h]).any() for k in fa)               # the predicted row follows the seed
    assert all((fa[k][h:] == fc[k][h:]).all() for k in fa)               # the real row does not
    assert any((fa[k][:h] != fd[k][:h]).any() for k in fa)               # ... and the checkpoint
    assert [r["mse"] for r in a] == [r["mse"] for r in b] and [r["mse"] for r in a] != [r["mse"] for r in c]
    summary = json.loads((tmp_path / "a" / "imagine.json").read_text())
    assert summary["clips"][0]["mse"] > 0 and summary["split"] == "train"
    # the codec's floor reads the real future only: the same for every seed, below a 4-step model's sample
    assert [r["codec_mse"] for r in a] == [r["codec_mse"] for r in c]
    assert all(0 <= r["codec_mse"] < r["mse"] for r in a)


def test_imagine_cli(tiny_run, tmp_path):
    r = _cli("imagine", "--checkpoint", str(tiny_run), "--split", "train", "--clips", "1", "--steps", "2",
             "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert "clip-000" in r.stdout and (tmp_path / "o" / "clip-000.mp4").is_file()
    r = _cli("imagine", "--checkpoint", str(tmp_path / "nothing"))
    assert r.returncode == 2 and "not a wamkit run" in r.stderr


# --------------------------------------------------------------------------- video pretraining


def test_video_pretrain_then_init_from_carries_the_world_model_and_its_codec(tmp_path, dataset, monkeypatch):
    from safetensors.torch import load_file

    from wamkit.runtime.train import checkpoint as ck
    from wamkit.runtime.train.trainer import Trainer, TrainingError

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    pre_cfg = resolve("video-pretrain", [_overlay(tmp_path, dataset, TINY_VAE)])
    assert set(pre_cfg.model.targets) == {"video"}
    pre = Trainer(pre_cfg, tmp_path / "runs" / "pre", log=lambda m: None)
    last = pre.train()
    assert "loss/action" not in last and last["loss/video"] > 0
    src = load_file(str(ck.latest(tmp_path / "runs" / "pre") / "model.safetensors"))
    logs: list[str] = []
    wam_cfg = resolve("mt-wam", [_overlay(tmp_path, dataset, {**TINY_VAE, "init_from": str(tmp_path / "runs" / "pre")})])
    wam = Trainer(wam_cfg, tmp_path / "runs" / "wam", log=logs.append)
    assert not any("fitting" in m for m in logs)  # the pretraining run's codec, not a new fit
    state = wam.model.state_dict()
    for k, v in src.items():
        if k.startswith(("backbone.", "proprio_encoder.")):
            assert torch.equal(state[k], v), k
    fork = wam.model.branch.fork_layer  # the branch's hot start copies the *loaded* backbone
    copied, donor = wam.model.branch.blocks[0].self_attn.state_dict(), wam.model.backbone.blocks[fork].self_attn.state_dict()
    assert all(torch.equal(copied[k], donor[k]) for k in donor)
    assert torch.equal(donor[next(iter(donor))], src[f"backbone.blocks.{fork}.self_attn.{next(iter(donor))}"])
    assert torch.equal(load_file(str(tmp_path / "runs" / "wam" / ck.CODEC_FILE))["latent_mean"],
                       load_file(str(tmp_path / "runs" / "pre" / ck.CODEC_FILE))["latent_mean"])
    wam.train()
    bad = resolve("fast-wam", [_overlay(tmp_path, dataset, {**TINY_VAE, "init_from": str(tmp_path / "runs" / "pre"),
                                                             "dims": {"text_dim": 384, "hidden_dim": 48}})])
    with pytest.raises(TrainingError, match=r"(?s)model.init_from .*shape of backbone\."):
        Trainer(bad, tmp_path / "runs" / "bad", log=lambda m: None)
    vel = resolve("mt-wam", [_overlay(tmp_path, dataset, {**TINY_VAE, "init_from": str(tmp_path / "runs" / "pre")})],
                  sets=["model.targets.video.predict=velocity"])
    with pytest.raises(ConfigError, match="model.targets.video: .* predict='residual'.*predict='velocity'"):
        Trainer(vel, tmp_path / "runs" / "vel", log=lambda m: None)  # the plan refuses it, as `check` does
    r = _cli("check", "--preset", "mt-wam", "--set", f"model.init_from={tmp_path / 'nowhere'}")
    assert r.returncode == 2 and "model.init_from: " in r.stderr
    other_overlay = _overlay(tmp_path, dataset, {"init_from": str(tmp_path / "runs" / "pre"),
                                                 "latent_codec": {"type": "space-to-depth"}})
    other = resolve("fast-wam", [other_overlay])
    with pytest.raises(ConfigError, match="model.init_from: .*latent codec 'conv-vae'"):
        Trainer(other, tmp_path / "runs" / "other", log=lambda m: None)
    # `check` refuses what training would: the codec and the video head's parameterisation
    r = _cli("check", "--preset", "fast-wam", "--config", str(other_overlay))
    assert r.returncode == 2 and "encodes video with latent codec 'conv-vae'" in r.stderr, r.stderr
    r = _cli("check", "--preset", "mt-wam", "--config", str(_overlay(tmp_path, dataset, {**TINY_VAE, "init_from": str(
        tmp_path / "runs" / "pre")})), "--set", "model.targets.video.predict=velocity")
    assert r.returncode == 2 and "trained its video head with predict='residual'" in r.stderr, r.stderr


def test_init_from_a_fastwam_checkpoint_loads_both_experts_and_is_checked(tmp_path, dataset):
    """``model.init_from`` takes a Fast-WAM checkpoint (lerobot and official key layouts) through
    the trainer: both experts and the proprio encoder come from it, strictly; ``check`` refuses
    a non-velocity target and names unknown keys; a shape mismatch names the key."""
    from safetensors.torch import save_file

    from wamkit.core.config.presets import ConfigError
    from wamkit.core.plan import plan as make_plan

    from wamkit.runtime.train.trainer import Trainer, TrainingError
    from wamkit.runtime.wam import WorldActionModel
    from wamkit.testing.reference import lerobot_fastwam

    sets = ["model.targets.video.predict=velocity", "model.latent_codec.type=space-to-depth"]
    overlay = _overlay(tmp_path, dataset)
    cfg = resolve("fast-wam", [overlay], sets=sets)
    shape = WorldActionModel(cfg)
    video, action, mot = lerobot_fastwam(cfg.model.dims, shape.asm.geometry, seed=4)
    proprio = {"proprio_encoder.weight": torch.randn_like(shape.proprio_encoder.weight),
               "proprio_encoder.bias": torch.randn_like(shape.proprio_encoder.bias)}
    layouts = {"lerobot": {f"model.mot.{k}": v for k, v in mot.state_dict().items()},
               "official": {f"mot.mixtures.{k.split('.')[3]}.blocks.{k.split('.')[1]}.{k.split('.', 4)[4]}"
                            if k.startswith("layers.") else f"mot.{k}": v for k, v in mot.state_dict().items()}}
    for name, sd in layouts.items():
        file = tmp_path / f"{name}.safetensors"
        save_file({k: v.detach().contiguous() for k, v in {**sd, **proprio}.items()}, str(file))
        make_plan(resolve("fast-wam", [overlay], sets=[*sets, f"model.init_from={file}"]))  # what check runs
        if name == "official":  # the same load on the model alone; the trainer's path below
            fresh = WorldActionModel(cfg)
            fresh.init_from_fastwam(file)
            assert torch.equal(fresh.action_expert.blocks[1].ffn[2].weight, action.blocks[1].ffn[2].weight)
            continue
        logs: list[str] = []
        t = Trainer(resolve("fast-wam", [overlay], sets=[*sets, f"model.init_from={file}"]),
                    tmp_path / "runs" / name, log=logs.append)
        try:
            assert any(f"model.init_from: Fast-WAM experts from {file}" in m for m in logs)
            assert torch.equal(t.model.action_expert.blocks[1].ffn[2].weight, action.blocks[1].ffn[2].weight)
            assert torch.equal(t.model.backbone.blocks[0].self_attn.q.weight, video.blocks[0].self_attn.q.weight)
            assert torch.equal(t.model.proprio_encoder.bias, proprio["proprio_encoder.bias"])
        finally:
            t.close()
    lerobot = tmp_path / "lerobot.safetensors"
    with pytest.raises(ConfigError, match=r"model.targets.video.predict: 'residual', but .* trained to predict 'velocity'"):
        make_plan(resolve("fast-wam", [overlay], sets=[f"model.init_from={lerobot}"]))
    junk = tmp_path / "junk.safetensors"
    save_file({**{k: v.detach().contiguous() for k, v in layouts["lerobot"].items()}, "optimizer.step": torch.zeros(1)},
              str(junk))
    with pytest.raises(ConfigError, match="model.init_from: .*keys of no known Fast-WAM layout: optimizer.step"):
        make_plan(resolve("fast-wam", [overlay], sets=[*sets, f"model.init_from={junk}"]))
    wide = resolve("fast-wam", [overlay], sets=[*sets, f"model.init_from={lerobot}", "model.dims.ffn_dim=96"])
    with pytest.raises(TrainingError, match=r"(?s)model.init_from: .*ffn"):
        Trainer(wide, tmp_path / "runs" / "wide", log=lambda m: None)


def test_teacher_horizons_follow_the_geometry_unless_set():
    """mt-wam at a geometry with two future latent frames checks ok (its teachers' horizons
    follow it); a horizon set by hand is kept, and a wrong one is refused naming both shapes."""
    from wamkit.core.config.presets import ConfigError
    from wamkit.core.plan import follow_geometry, geometry
    from wamkit.core.plan import plan as make_plan

    for frames, want in ((17, 1), (33, 2)):
        cfg = resolve("mt-wam", sets=[f"data.num_frames={frames}"])
        make_plan(cfg)
        filled = follow_geometry(cfg, geometry(cfg))
        assert geometry(cfg).future_frames == want
        assert {n: t.horizon for n, t in filled.model.teachers.items()} == {"tracker": want, "features": want}
    kept = resolve("mt-wam", sets=["data.num_frames=33", "model.teachers.tracker.horizon=1"])
    assert follow_geometry(kept, geometry(kept)).model.teachers["tracker"].horizon == 1
    with pytest.raises(ConfigError, match=r"model.teachers.tracker: gives tracks \(1, 64, 2\), .*needs \(2, 64, 2\)"):
        make_plan(kept)
