"""``wamkit imagine``: what the world model predicts, next to what happened.

For dataset windows (the run's own data, or held-out episodes), the model denoises the
future latents from the current frame's latents (:meth:`WorldActionModel.sample_video`),
the run's codec decodes them, and each clip is written as

* ``clip-NNN.png``: two rows — predicted, real — each ``current frame | future frames``;
* ``clip-NNN.mp4``: per future frame, ``current | predicted | real`` side by side;
* ``imagine.json``: per clip the window, the pixel MSE of the prediction against the real
  future frames and, for scale, of copying the current frame and of the codec's own
  reconstruction of the real future (the floor of any prediction made in its latent space).

The predicted frames are the model's sample: they change with ``seed`` and the checkpoint
(a test checks both) and never read the real future.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wamkit.runtime.video import write_mp4

HELDOUT_SEED, HELDOUT_EPISODES = 1000, 3


def heldout_config(cfg: Any, seed: int = HELDOUT_SEED, episodes: int = HELDOUT_EPISODES,
                   data_root: str | None = None) -> Any:
    """``cfg`` reading held-out episodes: a demo build with another rollout seed (never trained
    on), or the LeRobot dataset at ``data_root``."""
    data = cfg.model_dump(mode="json")
    if data_root:
        data["data"]["datasets"] = [{"root": str(data_root), "repo_id": "local/heldout"}]
    elif not data["data"]["datasets"]:
        data["data"]["demo"]["seed"] = seed
        data["data"]["demo"]["episodes"] = episodes
    else:
        raise ValueError("the run trained on its own datasets: name held-out data (--data ROOT)")
    return type(cfg).model_validate(data)


def _to_uint8(frames: torch.Tensor) -> np.ndarray:
    """``[3, T, H, W]`` in [-1, 1] → ``[T, H, W, 3]`` uint8 (RGB)."""
    x = ((frames.clamp(-1, 1) + 1) * 127.5).round().to(torch.uint8)
    return x.permute(1, 2, 3, 0).cpu().numpy()


def _write_png(path: Path, rows: list[np.ndarray], scale: int) -> None:
    import cv2

    grid = np.concatenate([np.concatenate(list(r), axis=1) for r in rows], axis=0)
    grid = cv2.resize(grid, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    if not cv2.imwrite(str(path), cv2.cvtColor(grid, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


def _write_mp4(path: Path, now: np.ndarray, pred: np.ndarray, real: np.ndarray, scale: int, fps: float) -> None:
    """The clip as an H.264 MP4: current frame | predicted | real, side by side."""
    write_mp4(path, [np.concatenate([now, p, r], axis=1) for p, r in zip(pred, real)], fps, scale)


def full_windows(ds: Any, n: int) -> list[int]:
    """``n`` window indices spread evenly over the windows whose whole future lies inside
    their episode (no padded frames)."""
    ep = ds.window_episodes()
    ahead = ds.cfg.num_frames - 1
    ok = np.flatnonzero(ep[:len(ep) - ahead] == ep[ahead:]) if len(ep) > ahead else np.arange(0)
    ok = ok if len(ok) else np.arange(len(ep))
    return ok[np.linspace(0, len(ok) - 1, min(n, len(ok))).round().astype(int)].tolist()


@torch.no_grad()
def imagine(run: Path, out: Path, clips: int = 8, split: str = "heldout", mode: str = "world", seed: int = 0,
            steps: int = 10, checkpoint: Path | None = None, data_root: str | None = None, scale: int = 3,
            log=print) -> list[dict[str, Any]]:
    """Write ``clips`` imagined clips of the run's last (or the given) checkpoint to ``out``."""
    from wamkit.core.weights import load_strict
    from wamkit.runtime.data.normalize import Normalizer
    from wamkit.runtime.eval.policy import resolve_checkpoint
    from wamkit.runtime.train.checkpoint import read_run_config
    from wamkit.runtime.train.pipeline import FrozenEncoders, collate, open_dataset
    from wamkit.runtime.wam import WorldActionModel

    run, ckpt = resolve_checkpoint(checkpoint or run)
    cfg = read_run_config(run)
    model = WorldActionModel(cfg).eval()
    model.check_imagines()  # before the dataset and the encoders: a run without future video is refused at once
    load_strict(model, ckpt / "model.safetensors")
    dcfg = heldout_config(cfg, data_root=data_root) if split == "heldout" else cfg
    ds, _ = open_dataset(dcfg, Normalizer.load(ckpt / "normalization.json"), log)
    enc = FrozenEncoders(cfg, torch.device("cpu"), model.asm)
    idx = full_windows(ds, clips)
    raw = collate([ds[i] for i in idx])
    video = raw["video"]                                                       # [B, 3, n, H, W]
    latents = enc.encode_video(video)
    ref = latents[:, :, :model.asm.geometry.ref_frames]
    text = torch.stack([enc.prompt(p) for p in raw["prompt"]])
    gen = torch.Generator().manual_seed(seed)
    future, _ = model.sample_video(ref, text, raw["proprio"], steps=steps, generator=gen, mode=mode)
    pred = enc.codec.decode(torch.cat([ref, future], dim=2))[:, :, 1:]         # [B, 3, n-1, H, W]
    real = video[:, :, 1:]
    recon = enc.codec.decode(latents)[:, :, 1:]                                # the codec's floor
    out.mkdir(parents=True, exist_ok=True)
    fps = ds.fps / cfg.data.video_stride
    results = []
    for i in range(len(idx)):
        valid = ~raw["video_is_pad"][i, 1:]
        mse = float((pred[i] - real[i]).pow(2).mean(dim=(0, 2, 3))[valid].mean()) if valid.any() else float("nan")
        copy = float((video[i, :, :1] - real[i]).pow(2).mean(dim=(0, 2, 3))[valid].mean()) if valid.any() else float("nan")
        floor = float((recon[i] - real[i]).pow(2).mean(dim=(0, 2, 3))[valid].mean()) if valid.any() else float("nan")
        now, p, r = _to_uint8(video[i, :, :1])[0], _to_uint8(pred[i]), _to_uint8(real[i])
        name = f"clip-{i:03d}"
        _write_png(out / f"{name}.png", [[now, *p], [now, *r]], scale)
        _write_mp4(out / f"{name}.mp4", now, p, r, scale, fps)
        results.append({"clip": name, "episode": int(raw["episode_index"][i]), "frame": int(raw["frame_index"][i]),
                        "task": raw["task"][i], "mse": mse, "copy_current_mse": copy,
                        "codec_mse": floor})
    summary = {"run": str(run), "checkpoint": str(ckpt), "split": split, "mode": mode, "seed": seed, "steps": steps,
               "mean_mse": float(np.nanmean([r["mse"] for r in results])),
               "mean_copy_current_mse": float(np.nanmean([r["copy_current_mse"] for r in results])),
               "mean_codec_mse": float(np.nanmean([r["codec_mse"] for r in results])),
               "clips": results}
    (out / "imagine.json").write_text(json.dumps(summary, indent=1))
    return results
