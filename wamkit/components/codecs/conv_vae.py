"""``conv-vae``: a small convolutional VAE trained on the dataset's own frames — the
CPU-scale counterpart of Wan2.2's video VAE.

Notable features:

* **compressive**: ``C`` latent channels per ``s × s`` pixel block and ``tf`` frames (16 per
  8×8×4 at the default, a 48× reduction), so with the backbone's 2×2 patch a token carries
  ``4·C`` = 64 values — fewer than the CPU model is wide (128), as the Wan VAE's 192 values
  are fewer than the paper model's 3 072; a lossless rearrangement gives 3 072;
* **causal in time like Wan's VAE**: the first frame is encoded alone (repeated ``tf``
  times), later frames in groups of ``tf`` stacked along channels; a 2-D conv net per group
  (pixel-unshuffle 2, residual blocks, stride-2 convs; mirrored decoder with nearest
  upsampling);
* **fitted on first use**: :func:`fit_conv_vae` trains it on random crops of the training
  windows (MSE + a small KL term, AdamW, cosine lr), then stores per-channel latent
  statistics so that ``encode`` returns normalised latents (zero mean, unit variance per
  channel, the scale the flow's noise has); the weights are content-addressed in the cache
  by the dataset's content and this config (see :mod:`wamkit.runtime.codec_cache`);
* ``weights``: a local safetensors file with the trained weights and statistics, loaded
  strictly (missing, unexpected or mis-shaped keys are named).

Shapes: ``encode`` ``[B, 3, T, H, W]`` in [-1, 1] → ``[B, C, 1 + (T-1)/tf, H/s, W/s]``;
``decode`` the inverse (clamped to [-1, 1]).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any, Callable, Literal

import torch
import torch.nn.functional as F
from pydantic import Field, field_validator, model_validator
from torch import nn

from wamkit.core.interfaces import BuildContext, CodecGeometry, FitRecipe, FittedCodec, FittedCodecConfig
from wamkit.core.progress import Progress
from wamkit.core.schedule import warmup_cosine
from wamkit.core.weights import save_atomic


class FitConfig(FitRecipe):
    """How ``conv-vae`` is trained when it has no ``weights`` yet."""

    batch_size: int = Field(default=32, gt=0, description="Crops per step.")
    crop: int = Field(default=32, gt=0, description="Square crop side in pixels (a multiple of the spatial factor).")
    lr: float = Field(default=2e-3, gt=0, description="Peak learning rate (AdamW, cosine to 1 %).")
    kl_weight: float = Field(default=1e-4, ge=0, description="Weight of the KL term (per latent value) against the MSE.")


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, c), c)  # up to 8 groups that divide the width


class _Res(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.body = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1),
                                  _norm(c), nn.SiLU(), nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


def _widths(width: int, stages: int) -> list[int]:
    return [min(width * 2**i, width * 4) for i in range(stages + 1)]


class _Encoder(nn.Module):
    def __init__(self, cin: int, latent: int, stages: int, width: int) -> None:
        super().__init__()
        w = _widths(width, stages)
        layers: list[nn.Module] = [nn.PixelUnshuffle(2), nn.Conv2d(4 * cin, w[0], 3, padding=1)]
        for i in range(stages):
            layers += [_Res(w[i]), nn.Conv2d(w[i], w[i + 1], 3, stride=2, padding=1)]
        layers += [_Res(w[-1]), _norm(w[-1]), nn.SiLU(), nn.Conv2d(w[-1], 2 * latent, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.net(x).chunk(2, dim=1)
        return mu, logvar.clamp(-30.0, 20.0)


class _Decoder(nn.Module):
    def __init__(self, cout: int, latent: int, stages: int, width: int) -> None:
        super().__init__()
        w = _widths(width, stages)
        layers: list[nn.Module] = [nn.Conv2d(latent, w[-1], 3, padding=1), _Res(w[-1])]
        for i in reversed(range(stages)):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(w[i + 1], w[i], 3, padding=1), _Res(w[i])]
        layers += [_norm(w[0]), nn.SiLU(), nn.Conv2d(w[0], 4 * cout, 3, padding=1),
                   nn.PixelShuffle(2)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class ConvVAE(FittedCodec):
    """Small convolutional VAE fitted on the dataset's frames (see the module docstring)."""

    name = "conv-vae"
    channels = 16
    spatial_factor = 8
    temporal_factor = 4

    class Config(FittedCodecConfig):
        type: Literal["conv-vae"] = Field(default="conv-vae", description=(
            "Small convolutional VAE trained on the dataset's own frames (compressive; the CPU-scale Wan VAE)."))
        channels: int = Field(default=16, ge=1, le=256, description="Latent channels C.")
        spatial_factor: int = Field(default=8, ge=2, le=64, description="s: latents are H/s × W/s (a power of 2).")
        temporal_factor: int = Field(default=4, ge=1, le=16, description=(
            "tf: frames per latent frame after the first, which is encoded alone (repeated tf times)."))
        width: int = Field(default=32, ge=4, le=512, description="Conv width at half resolution (doubles per stage, ≤ 4×).")
        fit: FitConfig = Field(default_factory=FitConfig, description="Training recipe used when `weights` is null.")

        @field_validator("spatial_factor")
        @classmethod
        def _power_of_two(cls, v: int) -> int:
            if v & (v - 1):
                raise ValueError("must be a power of 2")
            return v

        @model_validator(mode="after")
        def _crop(self) -> "ConvVAE.Config":
            if self.fit.crop % self.spatial_factor:
                raise ValueError(f"fit.crop ({self.fit.crop}) must be a multiple of spatial_factor ({self.spatial_factor})")
            return self

    @classmethod
    def declared(cls, config: "ConvVAE.Config") -> CodecGeometry:
        return CodecGeometry(config.channels, config.spatial_factor, config.temporal_factor)

    @classmethod
    def preflight(cls, config: "ConvVAE.Config") -> list[str]:
        from wamkit.core.io import missing_path
        from wamkit.core.weights import CheckpointError, read_shapes

        problems = missing_path("weights", config.weights, folder=False)
        if config.weights and not problems:  # present: its header must read as safetensors (a pickle does not)
            try:
                read_shapes([Path(config.weights).expanduser()])
            except CheckpointError as exc:
                problems.append(f"weights: {exc}")
        return problems

    def __init__(self, config: "ConvVAE.Config", ctx: BuildContext | None = None, *, untrained: bool = False) -> None:
        super().__init__()
        self.config = config
        self.channels, self.spatial_factor, self.temporal_factor = (
            config.channels, config.spatial_factor, config.temporal_factor)
        stages = int(math.log2(config.spatial_factor)) - 1
        cin = 3 * config.temporal_factor
        self.encoder = _Encoder(cin, config.channels, stages, config.width)
        self.decoder = _Decoder(cin, config.channels, stages, config.width)
        self.register_buffer("latent_mean", torch.zeros(config.channels))
        self.register_buffer("latent_std", torch.ones(config.channels))
        if untrained:
            return
        if config.weights is None:
            raise ValueError("latent codec 'conv-vae' has no weights (model.latent_codec.weights is null): "
                             "`wamkit train` fits it on the dataset first, or run `wamkit codec train`")
        self.load_weights(Path(config.weights).expanduser())
        if ctx is not None:
            self.to(ctx.device)
        self.freeze()

    @classmethod
    def fit(cls, config: "ConvVAE.Config", video: torch.Tensor, log: Callable[[str], None] = print,
            holdout: torch.Tensor | None = None, progress: Progress | None = None):
        """Train on windows ``video`` ``[N, 3, T, H, W]``; ``(codec, report)`` (see :func:`fit_conv_vae`)."""
        return fit_conv_vae(config, video, log, holdout, progress)

    def load_weights(self, path: Path) -> None:
        """Strict load of a weights file written by :func:`save_codec`."""
        from wamkit.core.weights import load_strict

        if not path.is_file():
            raise FileNotFoundError(f"latent codec 'conv-vae': weights file {str(path)!r} does not exist "
                                    f"(model.latent_codec.weights)")
        load_strict(self, path)

    # ------------------------------------------------------------------ grouping
    def _groups(self, video: torch.Tensor) -> torch.Tensor:
        """``[B, 3, T, H, W]`` → ``[B·n, 3·tf, H, W]`` (first frame repeated tf times)."""
        b, _, t, h, w = video.shape
        tf = self.temporal_factor
        n = 1 + (t - 1) // tf
        x = torch.cat([video[:, :, :1].expand(b, 3, tf, h, w), video[:, :, 1:]], dim=2)
        return x.reshape(b, 3, n, tf, h, w).permute(0, 2, 1, 3, 4, 5).reshape(b * n, 3 * tf, h, w)

    def _ungroup(self, x: torch.Tensor, b: int) -> torch.Tensor:
        """``[B·n, 3·tf, H, W]`` → ``[B, 3, 1 + (n-1)·tf, H, W]`` (copy 0 of the first group)."""
        tf = self.temporal_factor
        n = x.shape[0] // b
        h, w = x.shape[-2:]
        x = x.reshape(b, n, 3, tf, h, w).permute(0, 2, 1, 3, 4, 5).reshape(b, 3, n * tf, h, w)
        return torch.cat([x[:, :, :1], x[:, :, tf:]], dim=2)

    def _stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        return self.latent_mean.view(1, -1, 1, 1), self.latent_std.view(1, -1, 1, 1)

    def posterior(self, groups: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Un-normalised posterior ``(mu, logvar)`` ``[N, C, H/s, W/s]`` of frame groups."""
        return self.encoder(groups)

    def reconstruct_groups(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(z)

    # ------------------------------------------------------------------ codec API
    @torch.no_grad()
    def encode(self, video: torch.Tensor) -> torch.Tensor:
        """``[B, 3, T, H, W]`` in [-1, 1] → normalised latents ``[B, C, 1 + (T-1)/tf, H/s, W/s]``."""
        from wamkit.components.codecs.fixed import _check_video

        _check_video(self, video)
        b = video.shape[0]
        mu, _ = self.encoder(self._groups(video.float()))
        mean, std = self._stats()
        z = (mu - mean) / std
        n, c, h, w = z.shape
        return z.reshape(b, n // b, c, h, w).permute(0, 2, 1, 3, 4).contiguous()

    @torch.no_grad()
    def decode(self, latents: torch.Tensor) -> torch.Tensor:
        """Normalised latents ``[B, C, T', h, w]`` → video ``[B, 3, 1 + (T'-1)·tf, h·s, w·s]`` in [-1, 1]."""
        from wamkit.components.codecs.fixed import _check_latents

        _check_latents(self, latents)
        b, c, n, h, w = latents.shape
        mean, std = self._stats()
        z = latents.float().permute(0, 2, 1, 3, 4).reshape(b * n, c, h, w) * std + mean
        return self._ungroup(self.decoder(z), b).clamp(-1, 1)

    @classmethod
    def contract_config(cls, workdir: Path) -> "ConvVAE.Config":
        """A tiny codec fitted for a few steps on random frames (for the contract suite)."""
        cfg = cls.Config(channels=4, width=4, fit=FitConfig(steps=2, batch_size=2, crop=16))
        g = torch.Generator().manual_seed(0)
        video = torch.rand(4, 3, 5, 32, 32, generator=g) * 2 - 1
        codec, _ = fit_conv_vae(cfg, video, log=lambda *_: None)
        path = save_codec(codec, Path(workdir) / "conv-vae.safetensors")
        return cls.Config(channels=4, width=4, weights=str(path))


# ---------------------------------------------------------------------------------------------
# Fitting on windows of video
# ---------------------------------------------------------------------------------------------

def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    """PSNR in dB of two videos in [-1, 1] (peak-to-peak 2)."""
    mse = float((a.float() - b.float()).pow(2).mean())
    return float("inf") if mse == 0 else 10 * math.log10(4.0 / mse)


def fit_conv_vae(config: Any, video: torch.Tensor, log: Callable[[str], None] = print,
                 holdout: torch.Tensor | None = None, progress: Progress | None = None) -> tuple[Any, dict[str, float]]:
    """Train a ``conv-vae`` on windows ``video`` ``[N, 3, T, H, W]`` in [-1, 1].

    Random ``crop × crop`` crops (offsets on the latent grid) of random frame groups; loss
    = MSE + ``kl_weight`` · KL (per value). Then the per-channel latent statistics are set
    from the posterior means of every group. Returns the frozen codec and a report
    (training loss, PSNR on ``video`` and on ``holdout``, encode/decode windows per second).
    ``progress`` is told of every step (the runtime's shows a bar and paces the threads)."""
    fit = config.fit
    progress = progress or Progress()
    torch.manual_seed(fit.seed)
    g = torch.Generator().manual_seed(fit.seed)
    codec = ConvVAE(config, untrained=True)
    s = config.spatial_factor
    groups = codec._groups(video.float()).to(torch.float16)          # [N·n, 3·tf, H, W]
    n, _, hh, ww = groups.shape
    crop_h, crop_w = min(fit.crop, hh), min(fit.crop, ww)
    if crop_h % s or crop_w % s:
        raise ValueError(f"conv-vae: fit.crop {fit.crop} must be a multiple of the spatial factor {s}")
    params = list(codec.encoder.parameters()) + list(codec.decoder.parameters())
    opt = torch.optim.AdamW(params, lr=fit.lr, weight_decay=0.0, betas=(0.9, 0.99))
    sched = torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(fit.steps, 50, 0.01))  # 50 warmup steps, to 1 %
    codec.encoder.train()
    codec.decoder.train()
    t0, ema = time.perf_counter(), None
    for step in range(fit.steps):
        idx = torch.randint(0, n, (fit.batch_size,), generator=g)
        oy = torch.randint(0, (hh - crop_h) // s + 1, (fit.batch_size,), generator=g) * s
        ox = torch.randint(0, (ww - crop_w) // s + 1, (fit.batch_size,), generator=g) * s
        x = torch.stack([groups[i, :, y:y + crop_h, xx:xx + crop_w] for i, y, xx in
                         zip(idx.tolist(), oy.tolist(), ox.tolist())]).float()
        mu, logvar = codec.encoder(x)
        z = mu + torch.randn(mu.shape, generator=g) * (0.5 * logvar).exp()
        rec = codec.decoder(z)
        mse = F.mse_loss(rec, x)
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1 - logvar).mean()
        loss = mse + fit.kl_weight * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        m = mse.item()
        ema = m if ema is None else 0.98 * ema + 0.02 * m
        progress.update(1, psnr=10 * math.log10(4 / max(ema, 1e-12)))
        if (step + 1) % max(1, fit.steps // 10) == 0 or step + 1 == fit.steps:
            log(f"codec fit {step + 1}/{fit.steps} | mse {ema:.5f} (psnr {10 * math.log10(4 / max(ema, 1e-12)):.2f} dB) | "
                f"kl {kl.item():.3f} | {(step + 1) / (time.perf_counter() - t0):.1f} steps/s")
    codec.freeze()
    with torch.no_grad():  # per-channel statistics of the posterior means of every group
        mus = torch.cat([codec.encoder(groups[i:i + 64].float())[0] for i in range(0, n, 64)])
        codec.latent_mean.copy_(mus.mean(dim=(0, 2, 3)))
        codec.latent_std.copy_(mus.std(dim=(0, 2, 3)).clamp_min(1e-4))
    report = {"steps": fit.steps, "train_mse": ema or 0.0, "fit_seconds": time.perf_counter() - t0,
              "psnr_train": psnr(codec.decode(codec.encode(video[:64])), video[:64])}
    if holdout is not None and len(holdout):
        report["psnr_holdout"] = psnr(codec.decode(codec.encode(holdout)), holdout)
        report.update(throughput(codec, holdout[:32]))
    return codec, report


def throughput(codec: Any, video: torch.Tensor, repeats: int = 3) -> dict[str, float]:
    """Encode and decode speed in windows per second (best of ``repeats``), on ``video``'s device."""
    lat = codec.encode(video)
    best_e = best_d = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        codec.encode(video)
        best_e = min(best_e, time.perf_counter() - t)
        t = time.perf_counter()
        codec.decode(lat)
        best_d = min(best_d, time.perf_counter() - t)
    return {"encode_windows_per_s": len(video) / best_e, "decode_windows_per_s": len(video) / best_d}


def save_codec(codec: Any, path: Path, meta: dict[str, str] | None = None) -> Path:
    """Weights + latent statistics as one safetensors file (atomic)."""
    state = {k: v.detach().cpu().contiguous() for k, v in codec.state_dict().items()}
    save_atomic(state, Path(path), {"codec": codec.name, "config": codec.config.model_dump_json(), **(meta or {})})
    return Path(path)
