"""Teachers: LK tracker accuracy, feature-teacher comparison, extraction throughput (issue 6).

    .venv/bin/python benchmarks/teachers.py lk        [--clips 240]   # LK accuracy on the demo data
    .venv/bin/python benchmarks/teachers.py features  [--clips 240]   # offline feature-teacher candidates
    .venv/bin/python benchmarks/teachers.py speed     [--repeats 5]   # frames/s of each teacher
    .venv/bin/python benchmarks/teachers.py all

Data: clips of the embedded Meta-World demo dataset (``wamkit data demo``; 64×64 cameras
``corner`` and ``gripper``, 20 fps), each the frames 0, 16 and 32 of a window (P = 2, the
reference's teacher frames), windows starting every 20 frames of every episode, both
cameras. Nothing is downloaded.

``lk``: the demo data records no ground-truth motion, so the LK tracker is measured

* (a) on synthetic clips with known motion: f1 = W(f0), f2 = W(W(f0)) for a real demo
  frame f0 and a random warp W (a translation of up to ±3 px per axis, or an affine:
  that translation plus rotation ±3°, scale ±3 %, about the image centre; bilinear,
  reflected border), optionally with a photometric change (brightness ×[0.95, 1.05],
  Gaussian noise σ = 2/255). End-point error (EPE, 64-px camera pixels) of the points the
  tracker marks visible among those whose true position stays inside the image, the
  fraction of them marked visible, and the EPE over all of them;
* (b) on the real clips: forward–backward error (track f0 → fk, then fk → f0 from the
  estimate) for k = 1, 2 (16 and 32 frames), the fraction marked visible, and the
  displacement of points in static regions (no pixel of their window changes by more
  than 2/255 between f0 and fk: the true motion is 0).

``features``: candidates for the offline feature teacher, each at an 8×8 patch grid per
64-px camera (one patch per latent pixel under the default ×8 codec) and some at 16×16:

* (1) nearest-neighbour patch matching under a known warp: a real frame and the frame
  under a random affine (±3 px, ±3°, ±3 %) with photometric jitter (brightness ×[0.9, 1.1],
  contrast ×[0.9, 1.1], noise σ = 3/255); for each patch of the warped frame whose centre
  maps inside the original, the cosine nearest neighbour among the original's patches;
  top-1 accuracy (the patch containing the mapped centre) and within one patch;
* (2) signal to nuisance: mean cosine distance (1 − cos) per patch between real frames
  16 apart divided by the mean cosine distance under the photometric jitter alone (a
  good target changes with the scene, not with low-level appearance);
* dimension and frames/s.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import torch

from wamkit.teachers import DINOv2Teacher, EfficientNetLite0Teacher, LKTracker

CAMERAS = ("observation.images.corner", "observation.images.gripper")


# --------------------------------------------------------------------------- data


def demo_clips(max_clips: int, gap: int = 16, every: int = 20) -> torch.Tensor:
    """``[N, 3, 3, 64, 64]`` clips (frames 0, gap, 2·gap of windows) of the demo dataset, both cameras."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wamkit.data.demo import REPO_ID, default_demo_root

    root = default_demo_root()
    if not (root / "meta" / "info.json").is_file():
        raise SystemExit(f"no demo dataset at {root}: run `.venv/bin/wamkit data demo` first")
    ds0 = LeRobotDataset(REPO_ID, root=root)
    fps = ds0.meta.fps
    delta = {k: [0.0, gap / fps, 2 * gap / fps] for k in CAMERAS}
    ds = LeRobotDataset(REPO_ID, root=root, delta_timestamps=delta)
    clips = []
    for ep in range(ds.meta.total_episodes):
        e = ds.meta.episodes[ep]
        start, stop = int(e["dataset_from_index"]), int(e["dataset_to_index"])
        for i in range(start, stop - 2 * gap, every):
            item = ds[i]
            for k in CAMERAS:
                if not bool(item[f"{k}_is_pad"].any()):
                    clips.append(item[k])
    clips = torch.stack(clips)
    if len(clips) > max_clips:  # an even spread over the episodes
        clips = clips[torch.linspace(0, len(clips) - 1, max_clips).round().long()]
    return clips.float().clamp(0, 1)


def random_affine(rng: np.random.Generator, size: int, affine: bool, shift: float = 3.0) -> np.ndarray:
    """A 2×3 affine about the image centre: translation in ±shift px, and (affine) rotation ±3°, scale ±3 %."""
    tx, ty = rng.uniform(-shift, shift, 2)
    ang = math.radians(rng.uniform(-3, 3)) if affine else 0.0
    sc = rng.uniform(0.97, 1.03) if affine else 1.0
    c = (size - 1) / 2
    a = np.array([[sc * math.cos(ang), -sc * math.sin(ang)], [sc * math.sin(ang), sc * math.cos(ang)]])
    t = np.array([c, c]) - a @ np.array([c, c]) + np.array([tx, ty])
    return np.concatenate([a, t[:, None]], 1)


def compose(m2: np.ndarray, m1: np.ndarray) -> np.ndarray:
    """The 2×3 affine of applying m1, then m2."""
    a = np.vstack([m2, [0, 0, 1]]) @ np.vstack([m1, [0, 0, 1]])
    return a[:2]


def warp(img: torch.Tensor, m: np.ndarray) -> torch.Tensor:
    """Warp a ``[3, H, W]`` float image so that content at p moves to m·p (bilinear, reflected border)."""
    import cv2

    x = img.permute(1, 2, 0).numpy().astype(np.float32)
    h, w = x.shape[:2]
    out = cv2.warpAffine(x, m.astype(np.float64), (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)
    return torch.from_numpy(out).permute(2, 0, 1)


def photometric(img: torch.Tensor, rng: np.random.Generator, bright: float, contrast: float, noise: float):
    b = rng.uniform(1 - bright, 1 + bright)
    c = rng.uniform(1 - contrast, 1 + contrast)
    mean = img.mean()
    out = (img - mean) * c + mean
    out = out * b + torch.from_numpy(rng.normal(0, noise, img.shape).astype(np.float32))
    return out.clamp(0, 1)


def apply_pts(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ m[:, :2].T + m[:, 2]


# --------------------------------------------------------------------------- LK accuracy


def lk_synthetic(cfg: LKTracker.Config, clips: torch.Tensor, affine: bool, photo: bool, seed: int = 0):
    """(EPE of visible points, fraction visible, EPE of all points) in camera pixels, per future frame."""
    tracker = LKTracker(cfg)
    rng = np.random.default_rng(seed)
    size = clips.shape[-1]
    scale = cfg.image_size[1] / size  # teacher pixels per camera pixel
    p0 = tracker.points / scale - (scale - 1) / (2 * scale)  # query points in camera pixels
    epe_vis, epe_all, frac = [[], []], [[], []], [[], []]
    for clip in clips:
        f0 = clip[0]
        m1 = random_affine(rng, size, affine)
        ms = [m1, compose(m1, m1)]
        frames = [f0] + [warp(f0, m) for m in ms]
        if photo:
            frames = [frames[0]] + [photometric(f, rng, 0.05, 0.0, 2 / 255) for f in frames[1:]]
        out = tracker.extract(torch.stack(frames)[None])
        for k, m in enumerate(ms):
            gt = apply_pts(m, p0) - p0
            pos = p0 + gt
            inside = (pos >= 0).all(-1) & (pos <= size - 1).all(-1)
            est = out["tracks"][0, k].numpy() / scale
            vis = out["visible"][0, k].numpy()
            err = np.linalg.norm(est - gt, axis=-1)
            epe_all[k].extend(err[inside])
            epe_vis[k].extend(err[inside & vis])
            frac[k].append(vis[inside].mean() if inside.any() else np.nan)
    return ([float(np.mean(e)) for e in epe_vis], [float(np.nanmean(f)) for f in frac],
            [float(np.mean(e)) for e in epe_all], [float(np.median(e)) for e in epe_vis])


def lk_real(cfg: LKTracker.Config, clips: torch.Tensor):
    """Forward-backward error, fraction visible and static-point displacement, per future frame, per camera."""
    import torch.nn.functional as F

    from wamkit.teachers import resize_frames, to_gray_u8

    tracker = LKTracker(cfg)
    scale = cfg.image_size[1] / clips.shape[-1]
    res = {}
    for cam, sub in (("corner", clips[0::2]), ("gripper", clips[1::2])):
        fb, vis, static = [[], []], [[], []], [[], []]
        for clip in sub:
            gray = to_gray_u8(resize_frames(clip, cfg.image_size)).reshape(3, *cfg.image_size)
            pos, v = tracker.track(gray)
            p0 = tracker.points
            prev = p0
            for k in (1, 2):
                if cfg.mode == "direct":
                    back, _ = tracker._lk(gray[k], gray[0], pos[k - 1])
                else:  # back through every step
                    back = pos[k - 1]
                    for j in range(k, 0, -1):
                        back, _ = tracker._lk(gray[j], gray[j - 1], back)
                err = np.linalg.norm(back - p0, axis=-1) / scale
                fb[k - 1].extend(err)
                vis[k - 1].append(v[k - 1].mean())
                # static points: no pixel of the window around the query point changes by > 2/255
                diff = (clip[k] - clip[0]).abs().amax(0, keepdim=True)[None]
                r = cfg.window // 2 / scale
                moved = F.max_pool2d(diff, 2 * math.ceil(r) + 1, stride=1, padding=math.ceil(r))[0, 0].numpy()
                q = np.clip(np.round(p0 / scale - (scale - 1) / (2 * scale)).astype(int), 0, clip.shape[-1] - 1)
                still = moved[q[:, 1], q[:, 0]] <= 2 / 255
                disp = np.linalg.norm(pos[k - 1] - p0, axis=-1) / scale
                static[k - 1].extend(disp[still & v[k - 1]])
                prev = pos[k - 1]
        res[cam] = dict(
            fb_median=[float(np.median(e)) for e in fb],
            fb_below1=[float(np.mean(np.array(e) < 1.0)) for e in fb],
            visible=[float(np.mean(x)) for x in vis],
            static_disp=[float(np.mean(x)) if x else float("nan") for x in static],
            static_n=[len(x) for x in static])
    return res


def run_lk(args) -> None:
    clips = demo_clips(args.clips)
    print(f"{len(clips)} clips (frames 0, 16, 32; corner and gripper alternate)")
    base = LKTracker.Config()
    variants = [("default", {})]
    if not args.quick:
        variants += [("mode=chain", {"mode": "chain"}), ("image_size=128", {"image_size": (128, 128), "window": 31}),
                     ("window=9", {"window": 9}), ("window=21", {"window": 21}), ("levels=2", {"levels": 2}),
                     ("levels=4", {"levels": 4}), ("fb_threshold=0.5", {"fb_threshold": 0.5}),
                     ("fb_threshold=2", {"fb_threshold": 2.0})]
    print("(a) synthetic warps of real frames: EPE visible (px, k=1/k=2) | median | visible frac | EPE all")
    for name, upd in variants:
        cfg = base.model_copy(update=upd)
        for label, affine, photo in (("translate", False, False), ("affine", True, False),
                                     ("affine+photo", True, True)):
            ev, fr, ea, med = lk_synthetic(cfg, clips, affine, photo)
            print(f"  {name:18s} {label:13s} EPE {ev[0]:.3f}/{ev[1]:.3f}  med {med[0]:.3f}/{med[1]:.3f}  "
                  f"vis {fr[0]:.3f}/{fr[1]:.3f}  EPE-all {ea[0]:.2f}/{ea[1]:.2f}")
    print("(b) real clips: FB error median (px) | FB<1px | visible | static-point displacement (n), k=1/k=2")
    for name, upd in variants:
        cfg = base.model_copy(update=upd)
        for cam, r in lk_real(cfg, clips).items():
            print(f"  {name:18s} {cam:8s} FBmed {r['fb_median'][0]:.3f}/{r['fb_median'][1]:.3f}  "
                  f"FB<1 {r['fb_below1'][0]:.3f}/{r['fb_below1'][1]:.3f}  vis {r['visible'][0]:.3f}/{r['visible'][1]:.3f}"
                  f"  static {r['static_disp'][0]:.3f}/{r['static_disp'][1]:.3f} "
                  f"(n={r['static_n'][0]}/{r['static_n'][1]})")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["lk", "features", "speed", "all"], nargs="?", default="all")
    p.add_argument("--clips", type=int, default=240)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="defaults only, no sweeps")
    a = p.parse_args()
    if a.what in ("lk", "all"):
        run_lk(a)
