"""Teachers: LK tracker accuracy, feature-teacher comparison, extraction throughput (issue 6).

    .venv/bin/python benchmarks/teachers.py lk        [--clips 240]   # LK accuracy on the demo data
    .venv/bin/python benchmarks/teachers.py features  [--clips 240]   # offline feature-teacher candidates
    .venv/bin/python benchmarks/teachers.py speed     [--repeats 5] [--threads N]   # clips/s of each teacher
    .venv/bin/python benchmarks/teachers.py all

Data: clips of the embedded Meta-World demo dataset (``wamkit data demo``; 64×64 cameras
``corner`` and ``gripper``, 20 fps), each the frames 0, 16 and 32 of a window (P = 2, the
reference's teacher frames), windows starting every 20 frames of every episode, both
cameras. Nothing is downloaded.

``lk``: the demo data records no ground-truth motion, so the LK tracker is measured

* (a) on synthetic clips with known motion: f1 = W(f0), f2 = W(W(f0)) for a real demo
  frame f0 and a random warp W (a translation of up to ±3 px per axis, or an affine:
  that translation plus rotation ±3°, scale ±3 %, about the image centre; or ±10 px per
  axis; bilinear, reflected border), optionally with a photometric change (brightness
  ×[0.95, 1.05], Gaussian noise σ = 2/255). End-point error (EPE, 64-px camera pixels) of
  the points the tracker marks visible among those whose true position stays inside the
  image, the fraction of them marked visible, and the EPE over all of them;
* (b) on the real clips: forward–backward error (track f0 → fk, then back from the
  estimate, through every step in chain mode) for k = 1, 2 (16 and 32 frames) of the
  points LK converged on, the fraction marked visible, and the displacement of visible
  points in static regions (no pixel of their window changes by more than 2/255 between
  f0 and fk: the true motion is 0);
* (c) on the real clips against a fine-step reference: LK chained through all 32 frames
  (1-frame steps, checked at each step, at 128² with window 31); distance to it at frames
  16 and 32 over the points both keep, and the fraction of its points marked visible.

Each measurement runs for the defaults and for one-parameter variants (mode, pyramid
levels, window, forward–backward threshold, a 128² teacher image).

``features``: candidates for the offline feature teacher (EfficientNet-Lite0 stages at
several input sizes, dense HOG, colour histograms, raw pixels), mostly at an 8×8 patch
grid per 64-px camera (one patch per latent pixel under the default ×8 codec), some at
16×16:

* (1) nearest-neighbour patch matching under a known warp: a real frame and the frame
  under a random affine (±12 px, ±3°, ±3 %) with photometric jitter (brightness and
  contrast ×[0.9, 1.1], Gaussian blur σ ≤ 1 px, noise σ = 3/255); for each patch of the
  warped frame whose centre maps inside the original, the cosine nearest neighbour among
  the original's patches; top-1 accuracy (the patch containing the mapped centre), within
  one patch, and top-1 on textured patches;
* (2) signal to nuisance: mean cosine distance (1 − cos) per patch between real frames
  16 apart divided by the mean cosine distance under the photometric jitter alone (a
  good target changes with the scene, not with low-level appearance);
* dimension and frames/s.

``speed``: clips/s of each teacher at its default config (one 64×64 camera, 1 + P = 3
frames per clip); DINOv2 ViT-B/14 with random weights (speed does not depend on them).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import torch
from _timing import median_seconds as timed  # noqa: E402  (benchmarks/ is on sys.path)

from wamkit.components.teachers.classic import DINOv2Teacher, EfficientNetLite0Teacher, LKTracker

CAMERAS = ("observation.images.corner", "observation.images.gripper")


# --------------------------------------------------------------------------- data


def demo_clips(max_clips: int, gap: int = 16, every: int = 20, dense: bool = False) -> torch.Tensor:
    """``[N, 3, 3, 64, 64]`` clips (frames 0, gap, 2·gap of windows) of the demo dataset, both cameras
    (``dense``: every frame 0..2·gap, ``[N, 2·gap + 1, 3, 64, 64]``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from wamkit.runtime.data.demo import REPO_ID, default_demo_root

    root = default_demo_root()
    if not (root / "meta" / "info.json").is_file():
        raise SystemExit(f"no demo dataset at {root}: run `.venv/bin/wamkit data demo` first")
    ds0 = LeRobotDataset(REPO_ID, root=root)
    fps = ds0.meta.fps
    offsets = range(2 * gap + 1) if dense else (0, gap, 2 * gap)
    delta = {k: [i / fps for i in offsets] for k in CAMERAS}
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


def photometric(img: torch.Tensor, rng: np.random.Generator, bright: float, contrast: float, noise: float,
                blur: float = 0.0):
    """Brightness ×[1 ± bright], contrast ×[1 ± contrast] about the mean, Gaussian blur σ in [0, blur] px,
    Gaussian noise σ = noise."""
    if blur > 0:
        import cv2

        sigma = rng.uniform(0, blur)
        if sigma > 0.05:
            x = cv2.GaussianBlur(img.permute(1, 2, 0).numpy(), (0, 0), sigma, borderType=cv2.BORDER_REFLECT_101)
            img = torch.from_numpy(x).permute(2, 0, 1)
    b = rng.uniform(1 - bright, 1 + bright)
    c = rng.uniform(1 - contrast, 1 + contrast)
    mean = img.mean()
    out = (img - mean) * c + mean
    out = out * b + torch.from_numpy(rng.normal(0, noise, img.shape).astype(np.float32))
    return out.clamp(0, 1)


def apply_pts(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ m[:, :2].T + m[:, 2]


# --------------------------------------------------------------------------- LK accuracy


def lk_synthetic(cfg: LKTracker.Config, clips: torch.Tensor, affine: bool, photo: bool, seed: int = 0,
                 shift: float = 3.0):
    """(EPE of visible points, fraction visible, EPE of all points) in camera pixels, per future frame."""
    tracker = LKTracker(cfg)
    rng = np.random.default_rng(seed)
    size = clips.shape[-1]
    scale = cfg.image_size[1] / size  # teacher pixels per camera pixel
    p0 = tracker.points / scale - (scale - 1) / (2 * scale)  # query points in camera pixels
    epe_vis, epe_all, frac = [[], []], [[], []], [[], []]
    for clip in clips:
        f0 = clip[0]
        m1 = random_affine(rng, size, affine, shift)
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
    """Per camera and future frame: fraction LK converged, forward-backward error of those (median, < 1 px),
    fraction visible, and the displacement of visible points in static regions (mean, 95th percentile)."""
    import torch.nn.functional as F

    from wamkit.components.teachers.classic import resize_frames, to_gray_u8

    tracker = LKTracker(cfg)
    scale = cfg.image_size[1] / clips.shape[-1]
    p0 = tracker.points
    q = np.clip(np.round((p0 + 0.5) / scale - 0.5).astype(int), 0, clips.shape[-1] - 1)  # camera pixel of each point
    r = math.ceil(cfg.window / 2 / scale)  # window half-size in camera pixels
    res = {}
    for cam, sub in (("corner", clips[0::2]), ("gripper", clips[1::2])):
        conv, fb, vis, static = ([[], []] for _ in range(4))
        for clip in sub:
            gray = to_gray_u8(resize_frames(clip, cfg.image_size)).reshape(3, *cfg.image_size)
            pos, v = tracker.track(gray)
            for k in (1, 2):
                if cfg.mode == "direct":
                    fwd, ok = tracker._lk(gray[0], gray[k], p0, init=None if k == 1 else pos[0])
                    back, ok_b = tracker._lk(gray[k], gray[0], fwd)
                else:  # forward and back through every step
                    fwd, ok = p0, np.ones(len(p0), bool)
                    for j in range(1, k + 1):
                        fwd, o = tracker._lk(gray[j - 1], gray[j], fwd)
                        ok &= o
                    back, ok_b = fwd, np.ones(len(p0), bool)
                    for j in range(k, 0, -1):
                        back, o = tracker._lk(gray[j], gray[j - 1], back)
                        ok_b &= o
                good = ok & ok_b
                conv[k - 1].append(ok.mean())
                fb[k - 1].extend(np.linalg.norm(back - p0, axis=-1)[good] / scale)
                vis[k - 1].append(v[k - 1].mean())
                # static points: no pixel of the window around the point changes by more than 2/255
                diff = (clip[k] - clip[0]).abs().amax(0)[None, None]
                moved = F.max_pool2d(diff, 2 * r + 1, stride=1, padding=r)[0, 0].numpy()
                still = moved[q[:, 1], q[:, 0]] <= 2 / 255
                disp = np.linalg.norm(pos[k - 1] - p0, axis=-1) / scale
                static[k - 1].extend(disp[still & v[k - 1]])
        res[cam] = dict(
            converged=[float(np.mean(x)) for x in conv],
            fb_median=[float(np.median(e)) for e in fb],
            fb_below1=[float(np.mean(np.array(e) < 1.0)) for e in fb],
            visible=[float(np.mean(x)) for x in vis],
            static_mean=[float(np.mean(x)) if x else float("nan") for x in static],
            static_p95=[float(np.percentile(x, 95)) if x else float("nan") for x in static],
            static_n=[len(x) for x in static])
    return res


REFERENCE = LKTracker.Config(mode="chain", image_size=(128, 128), window=31, levels=3, fb_threshold=0.5)
"""The fine-step reference of :func:`lk_dense_reference`: chained LK at 128² through every frame."""


def _camera_px(pos: np.ndarray, scale: float) -> np.ndarray:
    return (pos + 0.5) / scale - 0.5


def lk_dense_reference(cfg: LKTracker.Config, dense: torch.Tensor, gap: int = 16, ref=None):
    """Agreement with a fine-step reference on real clips. The reference (:data:`REFERENCE`) chains LK
    through every frame 0 → 1 → … → 2·gap (1-frame steps, forward-backward checked at each step); the
    teacher sees frames 0, gap, 2·gap only. Per camera and future frame: mean / median distance (camera
    px) to the reference over points both keep, and the fraction of the reference's kept points the
    teacher marks visible. ``ref``: the reference's output, to reuse between candidates."""
    from wamkit.components.teachers.classic import resize_frames, to_gray_u8

    if ref is None:
        rt = LKTracker(REFERENCE)
        rs = REFERENCE.image_size[1] / dense.shape[-1]
        ref = []
        for clip in dense:
            gray = to_gray_u8(resize_frames(clip, REFERENCE.image_size)).reshape(len(clip), *REFERENCE.image_size)
            pos, vis = rt.track(gray)
            ref.append((_camera_px(pos[[gap - 1, 2 * gap - 1]], rs), vis[[gap - 1, 2 * gap - 1]]))
    tracker = LKTracker(cfg)
    scale = cfg.image_size[1] / dense.shape[-1]
    res = {}
    for c, cam in enumerate(("corner", "gripper")):
        dist, recall, n = [[], []], [[], []], [0, 0]
        for clip, (rpos, rvis) in zip(dense[c::2], ref[c::2]):
            gray = to_gray_u8(resize_frames(clip[[0, gap, 2 * gap]], cfg.image_size)).reshape(3, *cfg.image_size)
            pos, vis = tracker.track(gray)
            pos = _camera_px(pos, scale)
            for k in (0, 1):
                both = rvis[k] & vis[k]
                dist[k].extend(np.linalg.norm(pos[k] - rpos[k], axis=-1)[both])
                recall[k].append(vis[k][rvis[k]].mean() if rvis[k].any() else np.nan)
                n[k] += int(rvis[k].sum())
        res[cam] = dict(mean=[float(np.mean(d)) for d in dist], median=[float(np.median(d)) for d in dist],
                        p90=[float(np.percentile(d, 90)) for d in dist],
                        recall=[float(np.nanmean(r)) for r in recall], n=n)
    return res, ref


LK_VARIANTS = [("default", {}), ("mode=direct", {"mode": "direct"}), ("levels=0", {"levels": 0}),
               ("levels=2", {"levels": 2}), ("window=9", {"window": 9}), ("window=21", {"window": 21}),
               ("fb_threshold=1", {"fb_threshold": 1.0}),
               ("image 128, w31", {"image_size": (128, 128), "window": 31, "levels": 2})]


def run_lk(args) -> None:
    dense = demo_clips(args.clips, dense=True)
    clips = dense[:, [0, 16, 32]]
    print(f"{len(clips)} clips (frames 0, 16, 32 of windows; corner and gripper alternate); "
          f"defaults: {LKTracker.Config().model_dump()}")
    base = LKTracker.Config()
    variants = LK_VARIANTS if not args.quick else LK_VARIANTS[:1]
    print("(a) synthetic clips f0, W(f0), W(W(f0)) of real frames; k=1/k=2: EPE of visible points (px) | median | "
          "fraction visible | EPE of all points")
    for name, upd in variants:
        cfg = base.model_copy(update=upd)
        for label, affine, photo, shift in (("translate 3", False, False, 3.0), ("affine 3", True, False, 3.0),
                                            ("affine 3+photo", True, True, 3.0), ("translate 10", False, False, 10.0)):
            ev, fr, ea, med = lk_synthetic(cfg, clips, affine, photo, shift=shift)
            f = lambda xs, fmt=".3f": "/".join(format(x, fmt) for x in xs)  # noqa: E731
            print(f"  {name:16s} {label:15s} EPE {f(ev)}  med {f(med)}  vis {f(fr)}  EPE-all {f(ea, '.2f')}")
    print("(b) real clips, k=1/k=2: LK converged | FB error of those: median (px), < 1 px | visible | "
          "static visible points: mean, p95 displacement (px) (n)")
    for name, upd in variants:
        cfg = base.model_copy(update=upd)
        for cam, r in lk_real(cfg, clips).items():
            f = lambda key, fmt=".3f": "/".join(format(x, fmt) for x in r[key])  # noqa: E731
            print(f"  {name:16s} {cam:8s} conv {f('converged')}  FBmed {f('fb_median')}  FB<1 {f('fb_below1')}  "
                  f"vis {f('visible')}  static {f('static_mean')} p95 {f('static_p95')} (n={f('static_n', 'd')})")
    print("(c) real clips against a fine-step reference (LK chained through all 32 frames at 128², window 31), "
          "k=1/k=2: distance to it (px): mean | median | p90 | fraction of its points visible (its points)")
    ref = None
    for name, upd in variants:
        r, ref = lk_dense_reference(base.model_copy(update=upd), dense, ref=ref)
        for cam, x in r.items():
            f = lambda key, fmt=".3f": "/".join(format(v, fmt) for v in x[key])  # noqa: E731
            print(f"  {name:16s} {cam:8s} mean {f('mean')}  med {f('median')}  p90 {f('p90')}  "
                  f"recall {f('recall')} (n={f('n', 'd')})")


# --------------------------------------------------------------------------- feature candidates


def _cells(x: torch.Tensor, cell: int) -> torch.Tensor:
    """``[N, C, H, W]`` → per-cell sums ``[N, C, H/cell, W/cell]``."""
    return torch.nn.functional.avg_pool2d(x, cell) * cell * cell


def hog_features(images: torch.Tensor, cell: int = 8, bins: int = 9) -> torch.Tensor:
    """Dense HOG (Felzenszwalb / Dalal–Triggs style) per cell: unsigned-orientation histograms of the
    luma gradient, each normalised by the 4 overlapping 2×2-cell blocks around the cell, clipped at 0.2:
    ``[N, G, 4·bins]``."""
    import torch.nn.functional as F

    gray = (images * torch.tensor([0.299, 0.587, 0.114]).view(1, 3, 1, 1)).sum(1, keepdim=True)
    gx = F.pad(gray, (1, 1, 0, 0), mode="replicate")
    gy = F.pad(gray, (0, 0, 1, 1), mode="replicate")
    gx = gx[..., 2:] - gx[..., :-2]
    gy = gy[..., 2:, :] - gy[..., :-2, :]
    mag = torch.sqrt(gx**2 + gy**2)
    ang = torch.atan2(gy, gx) % math.pi  # unsigned
    pos = ang / math.pi * bins - 0.5
    lo = torch.floor(pos)
    w_hi = pos - lo
    hist = torch.zeros(images.shape[0], bins, *images.shape[-2:])
    for b_idx, w in ((lo % bins, 1 - w_hi), ((lo + 1) % bins, w_hi)):
        hist.scatter_add_(1, b_idx.long(), mag * w)
    h = _cells(hist, cell)  # [N, bins, gh, gw]
    energy = F.pad((h**2).sum(1, keepdim=True), (1, 1, 1, 1), mode="replicate")
    blocks = F.avg_pool2d(energy, 2, stride=1) * 4  # [N, 1, gh+1, gw+1]: 2×2-cell block energies
    outs = []
    for dy in (0, 1):
        for dx in (0, 1):
            e = blocks[..., dy:dy + h.shape[-2], dx:dx + h.shape[-1]]
            outs.append((h / torch.sqrt(e + 1e-6)).clamp(max=0.2))
    return torch.cat(outs, 1).flatten(2).transpose(1, 2)


def colour_hist_features(images: torch.Tensor, cell: int = 8, bins: int = 4) -> torch.Tensor:
    """Joint RGB histogram per cell (bins³, soft-free hard binning), square-rooted (Hellinger): ``[N, G, bins³]``."""
    q = (images.clamp(0, 1 - 1e-6) * bins).long()
    idx = (q[:, 0] * bins + q[:, 1]) * bins + q[:, 2]  # [N, H, W]
    onehot = torch.nn.functional.one_hot(idx, bins**3).permute(0, 3, 1, 2).float()
    h = _cells(onehot, cell) / (cell * cell)
    return h.sqrt().flatten(2).transpose(1, 2)


def raw_features(images: torch.Tensor, cell: int = 8) -> torch.Tensor:
    """The cell's RGB pixels, mean-subtracted per cell: ``[N, G, 3·cell²]``."""
    n, c, h, w = images.shape
    x = images.reshape(n, c, h // cell, cell, w // cell, cell).permute(0, 2, 4, 1, 3, 5)
    x = x.reshape(n, (h // cell) * (w // cell), c * cell * cell)
    return x - x.mean(-1, keepdim=True)


def candidates() -> dict:
    """name → (function ``[N, 3, 64, 64]`` → ``[N, G, d]``, grid side per 64-px camera)."""
    def eff(stage, size):
        t = EfficientNetLite0Teacher(EfficientNetLite0Teacher.Config(stage=stage, image_size=(size, size)))
        return lambda x: t.extract(torch.stack([x, x], 1))["features"][:, 0]

    hog = hog_features
    return {
        "raw RGB cell": (raw_features, 8),
        "colour hist 4³": (colour_hist_features, 8),
        "HOG 36": (hog, 8),
        "HOG + colour": (lambda x: torch.cat([hog(x), colour_hist_features(x)], -1), 8),
        "effnet s3 @64": (eff(3, 64), 8),
        "effnet s4 @128": (eff(4, 128), 8),
        "effnet s5 @128": (eff(5, 128), 8),
        "effnet s6 @256": (eff(6, 256), 8),
        "effnet s7 @256": (eff(7, 256), 8),
        "HOG 36 cell 4": (lambda x: hog_features(x, cell=4), 16),
        "effnet s3 @128": (eff(3, 128), 16),
        "effnet s5 @256": (eff(5, 256), 16),
    }


def _cos_nn(q: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    qn = torch.nn.functional.normalize(q, dim=-1)
    gn = torch.nn.functional.normalize(g, dim=-1)
    return (qn @ gn.transpose(-1, -2)).argmax(-1)


def run_features(args) -> None:
    clips = demo_clips(args.clips)
    rng = np.random.default_rng(0)
    size = clips.shape[-1]
    f0, f16 = clips[:, 0], clips[:, 1]
    ms = [random_affine(rng, size, affine=True, shift=12.0) for _ in range(len(clips))]
    warped = torch.stack([photometric(warp(f, m), rng, 0.1, 0.1, 3 / 255, 1.0) for f, m in zip(f0, ms)])
    jittered = torch.stack([photometric(f, rng, 0.1, 0.1, 3 / 255, 1.0) for f in f0])
    print(f"{len(clips)} frames; warp: ±12 px, ±3°, ±3 %; jitter: brightness/contrast ±10 %, blur σ ≤ 1 px, "
          f"noise 3/255")
    print(f"{'candidate':16s} {'grid':>5s} {'dim':>4s}  top-1  within-1  top-1(textured)  "
          f"signal/nuisance  frames/s (batch 8, {torch.get_num_threads()} threads)")
    for name, (fn, side) in candidates().items():
        cell = size // side
        with torch.no_grad():
            a, b, c, j = (torch.cat([fn(x) for x in frames.split(16)]) for frames in (f0, warped, f16, jittered))
        # ground truth: the original cell holding each warped cell centre
        ctr = (np.arange(side) + 0.5) * cell - 0.5
        yy, xx = np.meshgrid(ctr, ctr, indexing="ij")
        pts = np.stack([xx.ravel(), yy.ravel()], -1)
        nn = _cos_nn(b, a).numpy()
        hit, near, hit_t = [], [], []
        std = raw_features(f0, cell).std(-1).numpy()  # texture of each original cell
        for i, m in enumerate(ms):
            inv = np.linalg.inv(np.vstack([m, [0, 0, 1]]))[:2]
            src = apply_pts(inv, pts)
            ok = ((src >= 0) & (src <= size - 1)).all(-1)
            gt_r, gt_c = (src[:, 1] + 0.5) // cell, (src[:, 0] + 0.5) // cell
            gt_r, gt_c = np.clip(gt_r, 0, side - 1), np.clip(gt_c, 0, side - 1)
            pr, pc = nn[i] // side, nn[i] % side
            h1 = (pr == gt_r) & (pc == gt_c)
            n1 = (np.abs(pr - gt_r) <= 1) & (np.abs(pc - gt_c) <= 1)
            hit.extend(h1[ok])
            near.extend(n1[ok])
            tex = std[i][(gt_r * side + gt_c).astype(int)] > 0.03
            hit_t.extend(h1[ok & tex])
        cos = torch.nn.functional.cosine_similarity
        signal = (1 - cos(a, c, dim=-1)).mean()
        nuisance = (1 - cos(a, j, dim=-1)).mean()
        x = f0[:8]
        fps = 8 / timed(lambda: fn(x), args.repeats)
        print(f"{name:16s} {side:2d}x{side:<2d} {a.shape[-1]:4d}  {np.mean(hit):.3f}  {np.mean(near):.3f}     "
              f"{np.mean(hit_t):.3f}            {float(signal / nuisance):6.2f}        {fps:7.0f}")


# --------------------------------------------------------------------------- throughput


def run_speed(args) -> None:
    """Clips/s of each teacher at its default config: one camera, 1 + P = 3 frames of 64×64 per clip."""
    from transformers import Dinov2Config, Dinov2Model

    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {os.cpu_count()} CPUs; "
          f"clips of one 64×64 camera, 1+P = 3 frames; medians of {args.repeats} runs")
    teachers = {"lk-tracker": LKTracker(LKTracker.Config()),
                "efficientnet-lite0": EfficientNetLite0Teacher(EfficientNetLite0Teacher.Config())}
    with tempfile.TemporaryDirectory() as d:
        # DINOv2 ViT-B/14 with random weights (speed does not depend on them), config as facebook/dinov2-base
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            Dinov2Model(Dinov2Config(image_size=518)).save_pretrained(d)
        teachers["dinov2 (ViT-B/14, 224²)"] = DINOv2Teacher(DINOv2Teacher.Config(path=d))
        for name, t in teachers.items():
            batches = (1, 8) if "dinov2" not in name else (1, 4)
            for b in batches:
                x = torch.rand(b, 3, 3, 64, 64, generator=torch.Generator().manual_seed(0))
                x = torch.nn.functional.avg_pool2d(x.flatten(0, 1), 3, 1, 1).reshape(x.shape)  # some texture
                with torch.no_grad():
                    reps = args.repeats if "dinov2" not in name else max(2, args.repeats // 2)
                    dt = timed(lambda: t.extract(x), reps)
                imgs = 3 if name == "lk-tracker" else 2
                print(f"  {name:24s} batch {b:2d}: {b / dt:8.1f} clips/s = {b * imgs / dt:8.1f} images/s "
                      f"({dt * 1e3 / b:.1f} ms / clip); outputs {t.outputs}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=["lk", "features", "speed", "all"], nargs="?", default="all")
    p.add_argument("--clips", type=int, default=240)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--quick", action="store_true", help="defaults only, no sweeps")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    a = p.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    if a.what in ("lk", "all"):
        run_lk(a)
    if a.what in ("features", "all"):
        run_features(a)
    if a.what in ("speed", "all"):
        run_speed(a)
