"""Does the world model learn the world? Future-video error on **held-out episodes** at fixed
noise levels, per checkpoint, against the trivial predictors and the geometry's floor.

    .venv/bin/python benchmarks/world_model.py RUN [RUN ...] [--sigmas 0.2 0.5 0.8] [--samples 96]
        [--heldout-seed 1000 --heldout-episodes 3] [--last] [--json OUT.json]

Held-out data: for a run trained on the embedded demo, a second demo build with another
rollout seed (episodes never trained on); for a run on its own datasets, ``--data ROOT``.

For each σ, on the same windows and the same noise ``ε``:

* **velocity MSE** ``|v̂ − (ε − x0)|²`` per latent value (what training minimises, σ fixed,
  no time weight), for the model and for: *zero velocity* ``v̂ = 0``; *x̂0 = 0*
  (``v̂ = x_σ/σ``); *copy the reference* (``x̂0`` = reference latent, ``v̂ = (x_σ − ref)/σ``);
  and the **floor** of the geometry for a velocity head: a ``Linear(D → P)`` output spans
  at most ``D`` of the ``P = C·patch`` values of a token, so at least ``(P − D)/P`` of the
  unit noise variance is unpredictable (0 when ``P ≤ D``, and for x0 / residual heads);
* **pixel MSE** of the implied clean future ``x̂0 = x_σ − σ·v̂``, decoded by the run's codec,
  against the real future frames, next to copying the current frame — comparable across
  codecs (the codec's own reconstruction error is part of the model's number).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch


def floor_of(model) -> float:
    geom, d = model.asm.geometry, model.config.model.dims
    target = model._flow_target("video")
    if target is not None and target.parameterisation != "velocity":
        return 0.0
    p = geom.latent_channels * math.prod(model.backbone.patch)
    return max(0.0, (p - d.hidden_dim) / p)


def evaluate(run: Path, args) -> dict:
    from wamkit.core.weights import load_strict
    from wamkit.runtime.data.normalize import Normalizer
    from wamkit.runtime.imagine import full_windows, heldout_config
    from wamkit.runtime.train.checkpoint import read_run_config
    from wamkit.runtime.train.pipeline import BatchEncoder, collate, open_dataset
    from wamkit.runtime.wam import WorldActionModel

    cfg = read_run_config(run)
    torch.manual_seed(cfg.train.seed)
    model = WorldActionModel(cfg).eval()
    try:
        model.check_imagines()  # a run without future video has no world model to measure: before any data
    except ValueError as exc:
        raise SystemExit(f"world_model.py: {run}: {exc}") from None
    hcfg = heldout_config(cfg, args.heldout_seed, args.heldout_episodes, args.data)
    ds, sources = open_dataset(hcfg, Normalizer.load(run / "normalization.json"))
    idx = full_windows(ds, args.samples)  # spread over every held-out episode, futures inside the episode
    n = len(idx)
    raw = collate([ds[i] for i in idx])
    enc = BatchEncoder(cfg, torch.device("cpu"), model.asm)
    batch = enc(raw)
    g = model.asm.geometry
    lat = batch["latents"]
    ref, fut = lat[:, :, :g.ref_frames], lat[:, :, g.ref_frames:]
    valid = batch["latents_valid"].float()                                          # [B, Tf]
    vmask = valid[:, None, :, None, None]
    eps = torch.randn(fut.shape, generator=torch.Generator().manual_seed(7))
    target = eps - fut
    ctx = model.context(batch["text"], batch["proprio"])
    action = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(8))
    tf = enc.codec.temporal_factor
    video = raw["video"]                                                            # [B, 3, n, H, W]
    real_future = video[:, :, 1:]                                                   # frames of the future latents
    frame_valid = valid.repeat_interleave(tf, dim=1)[:, None, :, None, None]

    def vel_mse(pred):
        return float(((pred - target) ** 2 * vmask).sum() / (vmask.sum() * pred.shape[1] * pred.shape[3] * pred.shape[4]))

    def pix_mse(x0_hat):
        frames = enc.codec.decode(torch.cat([ref, x0_hat], dim=2))[:, :, 1:]
        return float(((frames - real_future) ** 2 * frame_valid).sum() / (frame_valid.sum() * 3 * frames.shape[3] * frames.shape[4]))

    copy_pix = float(((video[:, :, :1] - real_future) ** 2 * frame_valid).sum()
                     / (frame_valid.sum() * 3 * video.shape[3] * video.shape[4]))
    from wamkit.components.codecs.conv_vae import psnr

    recon = psnr(enc.codec.decode(lat), video)
    out = {"run": str(run), "preset": cfg.name, "codec": cfg.model.latent_codec.type, "codec_psnr": recon,
           "predict": model._flow_target("video").parameterisation, "windows": n,
           "heldout_episodes": int(len(set(zip(raw["dataset_index"], raw["episode_index"])))),
           "sigmas": args.sigmas, "floor": floor_of(model), "baselines": {}, "checkpoints": {},
           "copy_frame_pixel_mse": copy_pix}
    for s in args.sigmas:
        sig = torch.full((lat.shape[0],), s)
        x = model.video_flow.add_noise(fut, eps, sig)
        b = out["baselines"].setdefault(str(s), {})
        b["zero velocity"] = vel_mse(torch.zeros_like(target))
        b["x0 = 0"] = vel_mse(x / s)
        b["copy reference"] = vel_mse((x - ref[:, :, -1:]) / s)
    ckpts = sorted((p for p in (run / "checkpoints").iterdir() if p.is_dir() and not p.name.startswith(".")),
                   key=lambda p: int(p.name) if p.name.isdigit() else 0)
    todo = [("init", None)] + [(p.name, p) for p in (ckpts[-1:] if args.last else ckpts)]
    for name, path in todo:
        if path is not None:
            load_strict(model, path / "model.safetensors")
        row = out["checkpoints"].setdefault(name, {})
        for s in args.sigmas:
            sig = torch.full((lat.shape[0],), s)
            x = model.video_flow.add_noise(fut, eps, sig)
            t = model.video_flow.timestep(sig)
            with torch.no_grad():
                v, _ = model.velocities_full(ref, x, t, action, torch.full_like(t, 1000.0), ctx)
            row[str(s)] = {"velocity_mse": vel_mse(v), "pixel_mse": pix_mse(x - s * v)}
    return out


def report(res: dict) -> str:
    sig = res["sigmas"]
    lines = [f"## {res['run']} — {res['preset']}, codec {res['codec']} (held-out PSNR {res['codec_psnr']:.2f} dB), "
             f"predict {res['predict']} ({res['windows']} held-out windows, {res['heldout_episodes']} episodes)", "",
             "| velocity MSE | " + " | ".join(f"σ={s}" for s in sig) + " |", "|---|" + "---|" * len(sig)]
    for name in ("zero velocity", "x0 = 0", "copy reference"):
        lines.append(f"| {name} | " + " | ".join(f"{res['baselines'][str(s)][name]:.4f}" for s in sig) + " |")
    lines.append("| floor (geometry) | " + " | ".join(f"{res['floor']:.4f}" for _ in sig) + " |")
    for name, row in res["checkpoints"].items():
        cells = []
        for s in sig:
            v, c = row[str(s)]["velocity_mse"], res["baselines"][str(s)]["copy reference"]
            cells.append(f"{v:.4f} ({v / c:.2f}× copy)")
        lines.append(f"| model {name} | " + " | ".join(cells) + " |")
    lines += ["", "| pixel MSE of x̂0 | " + " | ".join(f"σ={s}" for s in sig) + " |", "|---|" + "---|" * len(sig),
              "| copy current frame | " + " | ".join(f"{res['copy_frame_pixel_mse']:.4f}" for _ in sig) + " |"]
    for name, row in res["checkpoints"].items():
        lines.append(f"| model {name} | " + " | ".join(f"{row[str(s)]['pixel_mse']:.4f}" for s in sig) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.2, 0.5, 0.8])
    ap.add_argument("--samples", type=int, default=96)
    from wamkit.runtime.imagine import HELDOUT_EPISODES, HELDOUT_SEED

    ap.add_argument("--heldout-seed", type=int, default=HELDOUT_SEED)
    ap.add_argument("--heldout-episodes", type=int, default=HELDOUT_EPISODES)
    ap.add_argument("--data", default=None, help="held-out LeRobot dataset folder (runs on their own data)")
    ap.add_argument("--last", action="store_true", help="only the initial model and the last checkpoint")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    results = [evaluate(r, args) for r in args.runs]
    for r in results:
        print(report(r), "\n")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
