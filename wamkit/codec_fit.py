"""Fitting latent codecs on the training data, content-addressed in the cache.

A codec class that sets ``fits_on_data = True`` (``conv-vae``) is trained on the dataset's
own windows the first time a config needs it with ``weights: null``. Its weights are keyed
by the **content** of the datasets (:func:`dataset_fingerprint`), the data geometry
(cameras, image size, window) and the codec config, so a regenerated dataset or a changed
recipe never reuses stale weights, and every later run with the same inputs loads them.

    config = ensure_codec(config, dataset, log)      # weights filled in, fitted if needed
    wamkit codec train --preset mt-wam               # the same, explicitly, with a report
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F

from .cache import TensorCache, fingerprint
from .io import write_text_atomic
from .plugins import registry
from .weights import save_atomic

FIT_VERSION = 1


def dataset_fingerprint(root: Path, chunk: int = 1 << 20) -> str:
    """sha256 over a LeRobot dataset's content: every file under ``meta/`` and ``data/`` in
    full, and each video file's size with its first and last ``chunk`` bytes (the videos
    are large; their metadata and table rows change whenever they do)."""
    root = Path(root)
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        rel = path.relative_to(root).as_posix()
        if rel.startswith((".", "wamkit")) or "/." in rel:
            continue
        h.update(rel.encode() + b"\0")
        size = path.stat().st_size
        h.update(str(size).encode() + b"\0")
        with open(path, "rb") as f:
            if rel.startswith(("meta/", "data/")) or size <= 2 * chunk:
                h.update(f.read())
            else:
                h.update(f.read(chunk))
                f.seek(size - chunk)
                h.update(f.read(chunk))
    return h.hexdigest()


def psnr(a: torch.Tensor, b: torch.Tensor) -> float:
    """PSNR in dB of two videos in [-1, 1] (peak-to-peak 2)."""
    mse = float((a.float() - b.float()).pow(2).mean())
    return float("inf") if mse == 0 else 10 * math.log10(4.0 / mse)


def _lr(step: int, total: int, warmup: int = 50) -> float:
    if step < warmup:
        return (step + 1) / warmup
    p = (step - warmup) / max(1, total - warmup)
    return 0.01 + 0.99 * 0.5 * (1 + math.cos(math.pi * p))


def fit_conv_vae(config: Any, video: torch.Tensor, log: Callable[[str], None] = print,
                 holdout: torch.Tensor | None = None) -> tuple[Any, dict[str, float]]:
    """Train a ``conv-vae`` on windows ``video`` ``[N, 3, T, H, W]`` in [-1, 1].

    Random ``crop × crop`` crops (offsets on the latent grid) of random frame groups; loss
    = MSE + ``kl_weight`` · KL (per value). Then the per-channel latent statistics are set
    from the posterior means of every group. Returns the frozen codec and a report
    (training loss, PSNR on ``video`` and on ``holdout``, encode/decode windows per second)."""
    from .learned_codec import ConvVAE

    fit = config.fit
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
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: _lr(i, fit.steps))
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


def collect_windows(dataset: Any, fit: Any) -> tuple[torch.Tensor, torch.Tensor]:
    """``fit.windows`` training windows spread evenly over the episodes that are not held out,
    and up to 64 windows of the held-out episodes (every ``fit.holdout_every``-th), as
    ``[N, 3, T, H, W]``."""
    episodes = dataset.window_episodes()                                    # [N] episode of each window
    uniq = np.unique(episodes)
    held = set(uniq[fit.holdout_every - 1::fit.holdout_every].tolist()) if len(uniq) >= fit.holdout_every else set()
    is_held = np.isin(episodes, list(held))
    train_idx, hold_idx = np.flatnonzero(~is_held), np.flatnonzero(is_held)

    def spread(idx: np.ndarray, k: int) -> list[int]:
        if len(idx) <= k:
            return idx.tolist()
        return idx[np.linspace(0, len(idx) - 1, k).round().astype(int)].tolist()

    def load(idx: list[int]) -> torch.Tensor:
        if not idx:
            return torch.zeros(0)
        return torch.stack([dataset[i]["video"] for i in idx])

    return load(spread(train_idx, fit.windows)), load(spread(hold_idx, 64))


def ensure_codec(config: Any, dataset: Any, log: Callable[[str], None] = print) -> Any:
    """``config`` with ``model.latent_codec.weights`` filled in when its codec fits on data
    and names no weights: the cached fit for this data and recipe, fitted now on a miss."""
    path, _ = fitted_codec(config, dataset, log)
    if path is None:
        return config
    data = config.model_dump(mode="json")
    data["model"]["latent_codec"]["weights"] = str(path)
    return type(config).model_validate(data)


def fitted_codec(config: Any, dataset: Any, log: Callable[[str], None] = print,
                 force: bool = False) -> tuple[Path | None, dict[str, Any]]:
    """``(weights path, fit report)`` of the config's data-fitted codec (None when the codec
    does not fit on data or already names its weights)."""
    lc = config.model.latent_codec
    cls = registry().get("latent_codec", lc.type)
    if not getattr(cls, "fits_on_data", False) or getattr(lc, "weights", None) is not None:
        return None, {}
    from .train.pipeline import cache_root

    d = config.data
    inputs = {"datasets": [dataset_fingerprint(s.root) for s in dataset.sources], "cameras": list(d.cameras),
              "image_size": list(d.image_size), "num_frames": d.num_frames, "video_stride": d.video_stride}
    cache = TensorCache(cache_root() / "codecs", fingerprint(lc.type, lc.model_dump(mode="json", exclude={"weights"}),
                                                             version=FIT_VERSION))
    path, report_path = cache.path(inputs), cache.path(inputs).with_suffix(".json")
    if not force and cache.read(inputs) is not None:
        report = json.loads(report_path.read_text()) if report_path.is_file() else {}
        log(f"latent codec {lc.type!r}: fitted weights from the cache ({path})")
        return path, report
    log(f"latent codec {lc.type!r}: fitting on the training data ({lc.fit.steps} steps; cached afterwards)")
    train, held = collect_windows(dataset, lc.fit)
    codec, report = cls.fit(lc, train, log, held)
    state = {k: v.detach().cpu().contiguous() for k, v in codec.state_dict().items()}
    cache.write(inputs, state)
    write_text_atomic(report_path, json.dumps(report, indent=1))
    held_txt = f", held-out PSNR {report['psnr_holdout']:.2f} dB" if "psnr_holdout" in report else ""
    log(f"latent codec {lc.type!r}: fitted in {report['fit_seconds']:.0f} s, train PSNR {report['psnr_train']:.2f} dB"
        f"{held_txt} → {path}")
    return path, report
