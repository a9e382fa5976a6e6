#!/usr/bin/env python
"""Train the lerobot peers, ACT and Diffusion Policy, on the wamkit demo dataset (CPU, offline).

    .venv/bin/python scripts/train_peers.py --policy act --nice 10         # -> runs/peers/act
    .venv/bin/python scripts/train_peers.py --policy diffusion --nice 10   # -> runs/peers/diffusion
    .venv/bin/python scripts/train_peers.py --policy act --dry-run   # print the command only
    .venv/bin/python scripts/train_peers.py check runs/peers/act     # open-loop action MAE on the data
    .venv/bin/python scripts/train_peers.py --policy act -- --dataset.image_transforms.enable=true
        # flags after `--` go to lerobot-train as they are: here lerobot's own colour / sharpness /
        # affine augmentation, the peers' counterpart of a wamkit run's data.augment

Each run is one ``lerobot-train`` (lerobot 0.6.1) on the demo dataset (``wamkit data demo``:
repo_id ``wamkit/metaworld-demo``, 5 Meta-World tasks, 50 episodes, 3641 frames, 20 fps,
cameras ``corner`` + ``gripper`` 64×64, state [4], action [4] in [-1, 1]). The output folder is
lerobot's: ``<out>/checkpoints/last/pretrained_model`` holds ``config.json``,
``model.safetensors`` and the saved ``policy_preprocessor.json`` / ``policy_postprocessor.json``
that :class:`wamkit.runtime.eval.peers.LeRobotPeerPolicy` loads. Beside it the script writes
``<out>/train_peers.log`` (lerobot's full output) and ``<out>/peer_summary.json`` (command,
parameter count, steps, batch size, wall time, the logged loss curve and the final loss).

The exact command (``--policy act``; ``$ROOT`` is the demo dataset folder,
``~/.cache/wamkit/datasets/metaworld-demo-9941bae6d7`` for the default build)::

    HF_HUB_OFFLINE=1 WANDB_MODE=disabled OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 nice -n 10 lerobot-train \\
      --dataset.repo_id=wamkit/metaworld-demo --dataset.root=$ROOT \\
      --dataset.use_imagenet_stats=false \\
      --output_dir=runs/peers/act --job_name=peer-act --seed=1000 \\
      --steps=560 --batch_size=16 --num_workers=1 --log_freq=20 --save_freq=280 \\
      --env_eval_freq=0 --eval_steps=0 --wandb.enable=false \\
      --policy.type=act --policy.device=cpu --policy.push_to_hub=false \\
      --policy.chunk_size=16 --policy.n_action_steps=8 \\
      --policy.vision_backbone=resnet18 --policy.pretrained_backbone_weights=null \\
      --policy.dim_model=256 --policy.n_heads=8 --policy.dim_feedforward=1024 \\
      --policy.n_encoder_layers=4 --policy.n_decoder_layers=1 \\
      --policy.use_vae=true --policy.latent_dim=32 --policy.n_vae_encoder_layers=4 \\
      --policy.kl_weight=10 --policy.dropout=0.1 \\
      --policy.optimizer_lr=1e-4 --policy.optimizer_lr_backbone=1e-4 --policy.optimizer_weight_decay=1e-4

and for ``--policy diffusion`` the same first five lines (``runs/peers/diffusion``,
``peer-diffusion``) with::

      --policy.type=diffusion --policy.device=cpu --policy.push_to_hub=false \\
      --policy.n_obs_steps=2 --policy.horizon=16 --policy.n_action_steps=8 --policy.drop_n_last_frames=7 \\
      --policy.vision_backbone=resnet18 --policy.pretrained_backbone_weights=null \\
      --policy.use_group_norm=true --policy.use_separate_rgb_encoder_per_camera=false \\
      --policy.spatial_softmax_num_keypoints=32 --policy.crop_shape=[56,56] --policy.crop_is_random=true \\
      --policy.down_dims=[64,128,256] --policy.kernel_size=5 --policy.n_groups=8 \\
      --policy.diffusion_step_embed_dim=64 \\
      --policy.noise_scheduler_type=DDIM --policy.num_train_timesteps=100 --policy.num_inference_steps=10 \\
      --policy.prediction_type=epsilon --policy.clip_sample=true \\
      --policy.optimizer_lr=1e-4 --policy.scheduler_name=cosine --policy.scheduler_warmup_steps=28

The choices (lerobot's defaults are for 96-480 px images, ImageNet-pretrained backbones,
GPUs and 100 k+ steps):

* **Geometry as wamkit**: action chunk 16, replanning every 8 steps (ACT ``chunk_size`` 16 /
  ``n_action_steps`` 8; Diffusion ``horizon`` 16 / ``n_action_steps`` 8 with the usual
  ``n_obs_steps`` 2, and ``drop_n_last_frames`` = horizon − n_action_steps − n_obs_steps + 1 = 7).
  Both cameras, the state, no language (neither policy reads ``task``).
* **No pretrained weights**: ImageNet ResNet weights cannot be downloaded here, so
  ``pretrained_backbone_weights=null`` (random init) and ``dataset.use_imagenet_stats=false``
  (the images are normalised with the dataset's own statistics, not ImageNet's). ResNet-18 is
  the smallest backbone either policy accepts (both require a torchvision ``resnet*``); at 64×64
  it gives a 2×2 feature map (4 tokens per camera for ACT). ACT keeps its FrozenBatchNorm
  backbone; Diffusion uses GroupNorm (``use_group_norm``, the original recipe without
  pretrained weights), one encoder shared by both cameras, and a random 56×56 crop (the
  original 84/96 ratio; centre crop at inference).
* **Scaled down**: ACT ``dim_model`` 512 → 256, ``dim_feedforward`` 3200 → 1024 (layer counts
  kept: 4 encoder, 1 decoder, 4 VAE encoder layers); Diffusion U-Net ``down_dims``
  (512, 1024, 2048) → (64, 128, 256), timestep embedding 128 → 64. Diffusion samples with DDIM in
  10 steps (trained on the 100-step DDPM schedule; the same training loss), as wamkit denoises
  in 10 steps.
* **Optimiser**: wamkit's peak lr 1e-4 for both. ACT: AdamW (its preset), constant lr, backbone
  lr raised from 1e-5 to 1e-4 since the backbone trains from scratch. Diffusion: Adam (its
  preset) with a cosine schedule, warm-up 5 % of the steps (wamkit's ``warmup_frac``; lerobot's
  500-step default is longer than the whole run).
* **CPU budget comparable to wamkit's default run** (800 steps × batch 16, ≈ 7 min on the
  2-core dev machine): batch 16 and 560 steps for both, 7.3 / 7.7 min of wall time. One torch
  thread (``OMP_NUM_THREADS=1``, ``--threads``): the 2 cores are shared with other jobs, and with
  2 threads under load a step went from 0.45 s (load ~2) to 2-12 s (thread
  oversubscription), while one thread holds 0.72 s (ACT) / 0.78 s (Diffusion) per step under the
  same load. Either policy's step is dominated by ResNet-18 on 2 cameras (Diffusion encodes 2
  frames per sample, but as 56×56 crops). One DataLoader worker (a second one only competes with
  training for the cores); a checkpoint half-way (``save_freq`` = steps / 2, a fallback should the
  run be cut) and the final one. ``scheduler_warmup_steps`` follows ``--steps`` (5 %, 28 at 560).
* **Off**: Weights & Biases (``--wandb.enable=false``, and ``WANDB_MODE=disabled``), the Hub
  (``--policy.push_to_hub=false``, ``HF_HUB_OFFLINE=1``), simulation eval during training
  (``--env_eval_freq=0``, no ``--env``), held-out loss (``--eval_steps=0``).

**accelerate**: ``lerobot-train`` needs the ``accelerate`` package (lerobot's ``accelerate-dep``
extra, ``accelerate>=1.14,<2``); wamkit's lock pins it (``peers`` extra). Each run is lerobot's own
entry point in a child process, ``python -m lerobot.scripts.lerobot_train <the flags above>``
(what the ``lerobot-train`` console script calls), so the dependency venv needs no executable on
PATH. A peer ACT run of 20 steps gave the same loss at every step as the single-process
stand-in module this script used before ``accelerate`` was in the lock (max |Δ| 0.0).

Results of the default runs (2026-12-13, shared 2-core CPU; details in benchmarks/README.md,
"Peers"): ACT 18.7 M parameters, 560 × 16 in 437 s, final loss 0.712 (L1 0.199), open-loop action
MAE 0.117 (constant mean action: 0.517); Diffusion 16.2 M parameters, 560 × 16 in 464 s, final
loss 0.212, MAE 0.623 (under-trained at this budget).

Extra ``lerobot-train`` flags can be appended after ``--`` (they come last, so they override):
``scripts/train_peers.py --policy act --steps 3 -- --policy.dim_model=32``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

ROOT = Path(__file__).resolve().parents[1]
POLICIES = ("act", "diffusion")
REPO_ID = "wamkit/metaworld-demo"
DEFAULT_STEPS = {"act": 560, "diffusion": 560}
DEFAULT_THREADS = 1
DEFAULT_BATCH = 16
SUMMARY = "peer_summary.json"
LOG = "train_peers.log"

POLICY_FLAGS: dict[str, list[str]] = {
    "act": [
        "--policy.type=act",
        "--policy.chunk_size=16",
        "--policy.n_action_steps=8",
        "--policy.vision_backbone=resnet18",
        "--policy.pretrained_backbone_weights=null",
        "--policy.dim_model=256",
        "--policy.n_heads=8",
        "--policy.dim_feedforward=1024",
        "--policy.n_encoder_layers=4",
        "--policy.n_decoder_layers=1",
        "--policy.use_vae=true",
        "--policy.latent_dim=32",
        "--policy.n_vae_encoder_layers=4",
        "--policy.kl_weight=10",
        "--policy.dropout=0.1",
        "--policy.optimizer_lr=1e-4",
        "--policy.optimizer_lr_backbone=1e-4",
        "--policy.optimizer_weight_decay=1e-4",
    ],
    "diffusion": [
        "--policy.type=diffusion",
        "--policy.n_obs_steps=2",
        "--policy.horizon=16",
        "--policy.n_action_steps=8",
        "--policy.drop_n_last_frames=7",
        "--policy.vision_backbone=resnet18",
        "--policy.pretrained_backbone_weights=null",
        "--policy.use_group_norm=true",
        "--policy.use_separate_rgb_encoder_per_camera=false",
        "--policy.spatial_softmax_num_keypoints=32",
        "--policy.crop_shape=[56,56]",
        "--policy.crop_is_random=true",
        "--policy.down_dims=[64,128,256]",
        "--policy.kernel_size=5",
        "--policy.n_groups=8",
        "--policy.diffusion_step_embed_dim=64",
        "--policy.noise_scheduler_type=DDIM",
        "--policy.num_train_timesteps=100",
        "--policy.num_inference_steps=10",
        "--policy.prediction_type=epsilon",
        "--policy.clip_sample=true",
        "--policy.optimizer_lr=1e-4",
        "--policy.scheduler_name=cosine",
        # --policy.scheduler_warmup_steps is added from --steps (5 %)
    ],
}


def default_dataset_root() -> Path:
    """The default demo build's folder (``wamkit.runtime.data.demo.default_demo_root()``)."""
    from wamkit.runtime.data.demo import default_demo_root

    return default_demo_root()


def lerobot_train_flags(policy: str, dataset_root: str | os.PathLike, output_dir: str | os.PathLike, *,
                        steps: int | None = None, batch_size: int = DEFAULT_BATCH, num_workers: int = 1,
                        log_freq: int = 20, save_freq: int | None = None, seed: int = 1000,
                        repo_id: str = REPO_ID, extra: Sequence[str] = ()) -> list[str]:
    """The ``lerobot-train`` flags of one peer run (``extra`` last, so it overrides).
    ``save_freq`` defaults to half the steps (0: the final checkpoint only)."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    steps = DEFAULT_STEPS[policy] if steps is None else int(steps)
    save_freq = steps // 2 if save_freq is None else int(save_freq)
    flags = [
        f"--dataset.repo_id={repo_id}",
        f"--dataset.root={Path(dataset_root)}",
        "--dataset.use_imagenet_stats=false",
        f"--output_dir={Path(output_dir)}",
        f"--job_name=peer-{policy}",
        f"--seed={seed}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        f"--num_workers={num_workers}",
        f"--log_freq={log_freq}",
        f"--save_freq={save_freq}",
        "--env_eval_freq=0",
        "--eval_steps=0",
        "--wandb.enable=false",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        *POLICY_FLAGS[policy],
    ]
    if policy == "diffusion":
        flags.append(f"--policy.scheduler_warmup_steps={max(1, round(0.05 * steps))}")
    return flags + list(extra)


def command(flags: Sequence[str]) -> list[str]:
    """The process to run: lerobot's ``lerobot-train`` entry point with ``flags``."""
    if importlib.util.find_spec("accelerate") is None:
        raise RuntimeError("lerobot-train needs the accelerate package, which this venv lacks; "
                           "run `bash scripts/setup.sh` (requirements.lock pins it)")
    return [sys.executable, "-m", "lerobot.scripts.lerobot_train", *flags]


def train_env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(HF_HUB_OFFLINE="1", HF_DATASETS_OFFLINE="1", WANDB_MODE="disabled", TOKENIZERS_PARALLELISM="false",
               PYTHONUNBUFFERED="1")
    return env


# ---------------------------------------------------------------------------------------------
# One run: the process, its log, a summary
# ---------------------------------------------------------------------------------------------

_LOG_LINE = re.compile(r"step:(\S+) smpl:\S+ ep:\S+ epch:(\S+) loss:(\S+)")
_PARAMS = re.compile(r"num_learnable_params=(\d+)")
_TOTAL = re.compile(r"num_total_params=(\d+)")


def _big(s: str) -> int:
    """Undo lerobot's ``format_big_number`` (``1K`` → 1000)."""
    units = {"K": 1e3, "M": 1e6, "B": 1e9, "T": 1e12, "Q": 1e15}
    return int(round(float(s[:-1]) * units[s[-1]])) if s and s[-1] in units else int(float(s))


_METRIC = re.compile(r"([\w/]+):(-?[0-9.]+(?:e[-+]?\d+)?)\b")


def _log_entry(line: str) -> dict[str, Any]:
    m = _LOG_LINE.search(line)
    entry: dict[str, Any] = {"step": _big(m[1]), "epoch": float(m[2]), "loss": float(m[3])}
    for k, v in _METRIC.findall(line[m.end():]):  # grdn, lr, updt_s, data_s, l1_loss, kld_loss, ...
        entry[k] = float(v)
    return entry


def parse_log(text: str) -> dict[str, Any]:
    """Parameter counts and the loss curve (every logged metric) from lerobot-train's output."""
    lines = [ln for ln in text.replace("\r", "\n").splitlines() if _LOG_LINE.search(ln)]
    curve = [_log_entry(ln) for ln in lines]
    params = _PARAMS.search(text)
    total = _TOTAL.search(text)
    return {"learnable_params": int(params[1]) if params else None,
            "total_params": int(total[1]) if total else None,
            "loss_curve": curve, "final_loss": curve[-1]["loss"] if curve else None}


def train(policy: str, output_dir: str | os.PathLike, dataset_root: str | os.PathLike | None = None, *,
          steps: int | None = None, batch_size: int = DEFAULT_BATCH, num_workers: int = 1, log_freq: int = 20,
          save_freq: int | None = None, seed: int = 1000, repo_id: str = REPO_ID, extra: Sequence[str] = (),
          nice: int = 0, timeout: float | None = None, quiet: bool = False,
          threads: int | None = DEFAULT_THREADS) -> dict[str, Any]:
    """Run one peer training; returns (and writes to ``<output_dir>/peer_summary.json``) the summary.
    ``threads`` sets ``OMP_NUM_THREADS`` / ``MKL_NUM_THREADS`` of the run (None or 0: torch's choice,
    all cores)."""
    out = Path(output_dir).resolve()
    if out.exists():
        raise FileExistsError(f"{out} exists (lerobot-train will not overwrite it); remove it or pass --overwrite")
    root = Path(dataset_root) if dataset_root is not None else default_dataset_root()
    if not (root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot dataset (no meta/info.json); build it with `wamkit data demo`")
    flags = lerobot_train_flags(policy, root, out, steps=steps, batch_size=batch_size, num_workers=num_workers,
                                log_freq=log_freq, save_freq=save_freq, seed=seed, repo_id=repo_id, extra=extra)
    cmd = command(flags)
    if nice:
        cmd = ["nice", "-n", str(nice), *cmd]
    out.parent.mkdir(parents=True, exist_ok=True)
    log_path = out.parent / f".{out.name}.{os.getpid()}.log"
    env = train_env()
    if threads:
        env.update(OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                                cwd=str(ROOT), text=True, bufsize=1)
        try:
            assert proc.stdout is not None
            for line in proc.stdout:
                log.write(line)
                log.flush()
                if not quiet:
                    sys.stdout.write(line)
                    sys.stdout.flush()
                if timeout is not None and time.perf_counter() - t0 > timeout:
                    proc.kill()
                    break
            rc = proc.wait()
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    wall = time.perf_counter() - t0
    text = log_path.read_text()
    if rc != 0 or not (out / "checkpoints" / "last" / "pretrained_model").is_dir():
        tail = "\n".join(text.splitlines()[-30:])
        raise RuntimeError(f"lerobot-train failed (exit {rc}), log {log_path}:\n{tail}")
    shutil.move(str(log_path), out / LOG)
    summary = {"policy": policy, "steps": steps if steps is not None else DEFAULT_STEPS[policy],
               "batch_size": batch_size, "num_workers": num_workers, "threads": threads, "nice": nice,
               "wall_s": round(wall, 1),
               "dataset_root": str(root), "output_dir": str(out),
               "pretrained_model": str(out / "checkpoints" / "last" / "pretrained_model"),
               "command": cmd, **parse_log(text)}
    (out / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def sanity_check(model: str | os.PathLike, dataset_root: str | os.PathLike | None = None, *,
                 episodes: Sequence[int] | None = None, repo_id: str = REPO_ID, threads: int = 1) -> dict[str, Any]:
    """Open-loop check of a trained peer through :class:`wamkit.runtime.eval.peers.LeRobotPeerPolicy`:
    each episode's recorded observations in order (``reset()`` first), the policy's action vs the
    recorded action at every frame. Mean absolute error overall, per dimension and per task,
    beside two references: always the dataset's mean action, and always zero."""
    import numpy as np
    import torch

    from wamkit.runtime.eval.peers import load_peer

    os.environ.update(HF_HUB_OFFLINE="1")
    torch.set_num_threads(threads)
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(dataset_root) if dataset_root is not None else default_dataset_root()
    ds = LeRobotDataset(repo_id, root=root)
    peer = load_peer(model)
    eps = ds.meta.episodes
    if episodes is None:  # the first episode of each task
        seen: dict[str, int] = {}
        for i in range(ds.meta.total_episodes):
            seen.setdefault(str(eps["tasks"][i][0]), i)
        episodes = sorted(seen.values())
    mean_action = np.asarray(ds.meta.stats["action"]["mean"], np.float32)
    errs, per_task, n_act, t_act = [], {}, 0, 0.0
    for e in episodes:
        lo, hi = int(eps["dataset_from_index"][e]), int(eps["dataset_to_index"][e])
        peer.reset()
        ep_err = []
        for i in range(lo, hi):
            fr = ds[i]
            obs = {k: (fr[k].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                   for k in fr if k.startswith("observation.images.")}
            obs["observation.state"] = fr["observation.state"].numpy()
            obs["task"] = fr["task"]
            t0 = time.perf_counter()
            a = peer.act(obs)
            t_act += time.perf_counter() - t0
            n_act += 1
            target = fr["action"].numpy()
            ep_err.append(np.abs(a - target))
            errs.append((np.abs(a - target), np.abs(mean_action - target), np.abs(target)))
        per_task[str(fr["task"])] = round(float(np.mean(ep_err)), 4)
    pol, mean_ref, zero_ref = (np.stack(x) for x in zip(*errs))
    return {"model": str(peer.path), "policy": peer.name, "n_action_steps": peer.n_action_steps,
            "episodes": list(map(int, episodes)), "frames": len(errs),
            "mae": round(float(pol.mean()), 4), "mae_per_dim": [round(float(x), 4) for x in pol.mean(0)],
            "mae_per_task": per_task, "mae_mean_action": round(float(mean_ref.mean()), 4),
            "mae_zero_action": round(float(zero_ref.mean()), 4),
            "act_ms_mean": round(1000 * t_act / max(n_act, 1), 2), "threads": threads}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["check"]:
        p = argparse.ArgumentParser(prog="train_peers.py check", description=sanity_check.__doc__)
        p.add_argument("model", type=Path, help="a run folder or pretrained_model folder")
        p.add_argument("--dataset-root", type=Path)
        p.add_argument("--repo-id", default=REPO_ID)
        p.add_argument("--episodes", type=int, nargs="*", help="default: the first episode of each task")
        p.add_argument("--threads", type=int, default=1)
        a = p.parse_args(argv[1:])
        r = sanity_check(a.model, a.dataset_root, episodes=a.episodes, repo_id=a.repo_id, threads=a.threads)
        print(json.dumps(r, indent=2))
        return 0
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", choices=POLICIES, required=True)
    p.add_argument("--output-dir", type=Path, help="default runs/peers/<policy>")
    p.add_argument("--dataset-root", type=Path, help="default: the default demo build (wamkit data demo)")
    p.add_argument("--repo-id", default=REPO_ID)
    p.add_argument("--steps", type=int, help=f"default {DEFAULT_STEPS}")
    p.add_argument("--batch-size", type=int, default=DEFAULT_BATCH)
    p.add_argument("--num-workers", type=int, default=1)
    p.add_argument("--log-freq", type=int, default=20)
    p.add_argument("--save-freq", type=int, help="checkpoint every N steps (default steps/2; 0: final only)")
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--nice", type=int, default=0, help="run lerobot-train under `nice -n N`")
    p.add_argument("--threads", type=int, default=DEFAULT_THREADS,
                   help=f"OMP_NUM_THREADS of the run (default {DEFAULT_THREADS}; 0: torch's choice, all cores)")
    p.add_argument("--timeout", type=float, help="kill the run after this many seconds")
    p.add_argument("--overwrite", action="store_true", help="remove an existing output folder first")
    p.add_argument("--dry-run", action="store_true", help="print the command and exit")
    p.add_argument("--quiet", action="store_true", help="do not echo lerobot's output")
    a = p.parse_args(argv)
    out = a.output_dir or ROOT / "runs" / "peers" / a.policy
    if a.dry_run:
        root = a.dataset_root or default_dataset_root()
        flags = lerobot_train_flags(a.policy, root, out, steps=a.steps, batch_size=a.batch_size,
                                    num_workers=a.num_workers, log_freq=a.log_freq, save_freq=a.save_freq,
                                    seed=a.seed, repo_id=a.repo_id, extra=extra)
        env = f"OMP_NUM_THREADS={a.threads} MKL_NUM_THREADS={a.threads} " if a.threads else ""
        nice = f"nice -n {a.nice} " if a.nice else ""
        print(f"HF_HUB_OFFLINE=1 WANDB_MODE=disabled {env}{nice}" + " \\\n  ".join(command(flags)))
        return 0
    if a.overwrite and Path(out).exists():
        shutil.rmtree(out)
    s = train(a.policy, out, a.dataset_root, steps=a.steps, batch_size=a.batch_size, num_workers=a.num_workers,
              log_freq=a.log_freq, save_freq=a.save_freq, seed=a.seed, repo_id=a.repo_id, extra=extra, nice=a.nice, timeout=a.timeout,
              quiet=a.quiet, threads=a.threads)
    print(json.dumps({k: v for k, v in s.items() if k not in ("loss_curve", "command")}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
