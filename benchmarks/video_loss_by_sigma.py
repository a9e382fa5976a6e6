"""Is the video expert learning? Future-video velocity MSE at fixed noise levels, per checkpoint.

    .venv/bin/python benchmarks/video_loss_by_sigma.py RUN [--samples 32] [--sigmas 0.2 0.5 0.8 0.95]

The training loss mixes noise levels (shift 5 puts most σ near 1) and a per-sample weight, so
its curve hides progress. This evaluates the plain MSE of the velocity ``ε − x0`` on fixed
windows with fixed noise at fixed σ, for: the zero predictor (E|ε − x0|²), the
"copy the reference frame" predictor (x0 := reference latent, so ε̂ = (x_σ − (1 − σ)·ref)/σ),
the model at initialisation (seeded as training seeds it) and every checkpoint of RUN.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.2, 0.5, 0.8, 0.95])
    args = ap.parse_args()

    from wamkit.data.normalize import Normalizer
    from wamkit.train.checkpoint import read_run_config
    from wamkit.train.pipeline import BatchEncoder, collate, open_dataset
    from wamkit.wam import WorldActionModel
    from wamkit.weights import load_strict

    run = Path(args.run)
    cfg = read_run_config(run)
    ds, sources = open_dataset(cfg, Normalizer.load(run / "normalization.json"))
    idx = torch.randperm(len(ds), generator=torch.Generator().manual_seed(123))[:args.samples].tolist()
    raw = collate([ds[i] for i in idx])
    torch.manual_seed(cfg.train.seed)
    model = WorldActionModel(cfg).eval()
    enc = BatchEncoder(cfg, torch.device("cpu"), model.asm.geometry)
    batch = enc(raw, sources)
    g = model.asm.geometry
    lat = batch["latents"]
    ref, fut = lat[:, :, :g.ref_frames], lat[:, :, g.ref_frames:]
    valid = batch["latents_valid"][:, None, :, None, None].float()
    eps = torch.randn(fut.shape, generator=torch.Generator().manual_seed(7))
    target = eps - fut
    ctx = model.context(batch["text"], batch["proprio"])
    action = torch.randn(batch["actions"].shape, generator=torch.Generator().manual_seed(8))

    def mse(pred):
        return float(((pred - target) ** 2 * valid).sum() / (valid.sum() * pred.shape[1] * pred.shape[3] * pred.shape[4]))

    rows = {}
    for s in args.sigmas:
        sig = torch.full((lat.shape[0],), s)
        x = model.video_flow.add_noise(fut, eps, sig)
        copy = (x - (1 - s) * ref) / s - ref
        rows.setdefault("zero predictor", []).append(mse(torch.zeros_like(target)))
        rows.setdefault("copy reference", []).append(mse(copy))
    ckpts = [("init", None)] + [(p.name, p) for p in sorted((run / "checkpoints").iterdir()) if p.is_dir()
                                and not p.name.startswith(".")]
    for name, path in ckpts:
        if path is not None:
            load_strict(model, path / "model.safetensors")
        for s in args.sigmas:
            sig = torch.full((lat.shape[0],), s)
            x = model.video_flow.add_noise(fut, eps, sig)
            t = model.video_flow.timestep(sig)
            with torch.no_grad():
                v, _ = model.velocities_full(ref, x, t, action, torch.full_like(t, 1000.0), ctx)
            rows.setdefault(f"model {name}", []).append(mse(v))
    print(f"{'predictor':<20}" + "".join(f"  σ={s:<6}" for s in args.sigmas))
    for k, vals in rows.items():
        print(f"{k:<20}" + "".join(f"  {v:<8.4f}" for v in vals))


if __name__ == "__main__":
    main()
