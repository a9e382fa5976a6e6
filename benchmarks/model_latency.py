"""Inference latency per replan and training-step time at the CPU default size, for
wamkit's presets and for lerobot's Fast-WAM port at identical dimensions, in one run.

    .venv/bin/python benchmarks/model_latency.py [--repeats 5]

Replan = observation latents → 10-step action chunk (batch 1). "uncached" recomputes the
reference-frame tokens in every denoising step (what the KV cache saves); "compiled" runs the
blocks through ``torch.compile`` (``wamkit eval --compile``), timed after compiling.
Training step = forward + backward of the video and action flow losses (batch 8).
"""

from __future__ import annotations

import argparse
import warnings

import torch
from _timing import median_seconds  # benchmarks/ is on sys.path

from wamkit.core.config.presets import resolve
from wamkit.runtime import compiled
from wamkit.runtime.wam import WorldActionModel

warnings.filterwarnings("ignore", message=".*autocast.*")


def timed(fn, repeats: int) -> float:
    """Median milliseconds of ``fn()``."""
    return median_seconds(fn, repeats) * 1000


def inputs(model: WorldActionModel, b: int):
    g, d = model.asm.geometry, model.config.model.dims
    gen = torch.Generator().manual_seed(0)
    lat = torch.randn(b, g.latent_channels, g.ref_frames + g.future_frames, g.grid[0] * 2, g.grid[1] * 2, generator=gen)
    return {"latents": lat, "latents_valid": torch.ones(b, g.future_frames, dtype=torch.bool),
            "actions": torch.randn(b, g.action_horizon, g.action_dim, generator=gen),
            "actions_valid": torch.ones(b, g.action_horizon, dtype=torch.bool),
            "text": torch.randn(b, 16, d.text_dim, generator=gen), "proprio": torch.randn(b, g.proprio_dim, generator=gen)}


def ours(repeats: int) -> dict[str, float]:
    out = {}
    for preset in ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"):
        model = WorldActionModel(resolve(preset)).eval()
        b = inputs(model, 1)
        ref = b["latents"][:, :, :1]
        with torch.no_grad():
            out[preset] = timed(lambda: model.sample_actions(ref, b["text"], b["proprio"], steps=10), repeats)
            if preset == "fast-wam":
                inf = model.inference_layout()
                ctx = model.context(b["text"], b["proprio"])
                out["fast-wam uncached"] = timed(lambda: model.action_flow.sample(
                    lambda a, t: model.velocities_full(ref, None, None, a, t, ctx, layout=inf)[1],
                    torch.randn(1, model.asm.geometry.action_horizon, model.asm.geometry.action_dim), 10), repeats)
            if preset in ("fast-wam", "mt-wam"):  # the compiled fast path (wamkit eval --compile)
                compiled.compile_regions(model, "cpu")
                out[f"{preset} compiled"] = timed(lambda: model.sample_actions(ref, b["text"], b["proprio"], steps=10),
                                                  repeats)
    return out


def train_step_ours(repeats: int) -> float:
    model = WorldActionModel(resolve("fast-wam")).train()
    batch = inputs(model, 8)

    def step():
        model.zero_grad(set_to_none=True)
        model.losses(batch)[0].backward()

    return timed(step, repeats)


def lerobot(repeats: int) -> dict[str, float]:
    from lerobot.policies.fastwam import wan

    from wamkit.testing.reference import joint_mask_rows, lerobot_fastwam

    cfg = resolve("fast-wam")
    model = WorldActionModel(cfg)
    d, g = cfg.model.dims, model.asm.geometry
    video, action, mot = lerobot_fastwam(d, g, std=None)
    b1 = inputs(model, 1)
    ctx = torch.randn(1, 17, d.text_dim)
    ref = b1["latents"][:, :, :1]

    def replan():
        pv = video.pre_dit(ref, torch.zeros(1), ctx, fuse_vae_embedding_in_latents=True)
        sv = pv["tokens"].shape[1]
        cache = mot.prefill_video_cache(pv["tokens"], pv["freqs"], pv["t_mod"],
                                        {"context": pv["context"], "mask": pv["context_mask"]},
                                        torch.ones(sv, sv, dtype=torch.bool))
        sa = g.action_horizon
        joint = torch.ones(sv + sa, sv + sa, dtype=torch.bool)
        joint[:sv, sv:] = False
        x = torch.randn(1, sa, g.action_dim)
        grid = wan.video_dit.get_sampling_sigmas(10, 5.0).tolist() + [0.0]
        for i in range(10):
            pa = action.pre_dit(x, torch.tensor([grid[i] * 1000]), ctx)
            h = mot.forward_action_with_video_cache(pa["tokens"], pa["freqs"], pa["t_mod"],
                                                    {"context": pa["context"], "mask": pa["context_mask"]},
                                                    cache, joint, sv)
            x = x + action.post_dit(h, pa) * (grid[i + 1] - grid[i])
        return x

    with torch.no_grad():
        mot.eval()
        t_replan = timed(replan, repeats)
    mot.train()
    b = inputs(model, 8)
    ctx8 = torch.randn(8, 17, d.text_dim)

    def step():
        mot.zero_grad(set_to_none=True)
        tv = torch.rand(8) * 1000
        ta = torch.rand(8) * 1000
        pv = video.pre_dit(b["latents"], tv, ctx8, fuse_vae_embedding_in_latents=True)
        pa = action.pre_dit(b["actions"], ta, ctx8)
        mask = joint_mask_rows(video, pv, pa["tokens"].shape[1])
        out = mot({"video": pv["tokens"], "action": pa["tokens"]}, mask, {"video": pv["freqs"], "action": pa["freqs"]},
                  {"video": {"context": pv["context"], "mask": pv["context_mask"]},
                   "action": {"context": pa["context"], "mask": pa["context_mask"]}},
                  {"video": pv["t_mod"], "action": pa["t_mod"]})
        loss = video.post_dit(out["video"], pv)[:, :, 1:].pow(2).mean() + action.post_dit(out["action"], pa).pow(2).mean()
        loss.backward()

    return {"lerobot fastwam replan": t_replan, "lerobot fastwam train step": timed(step, repeats)}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    cfg = resolve("fast-wam")
    m = WorldActionModel(cfg)
    print(f"CPU default: dims {cfg.model.dims.model_dump()}; tokens "
          + ", ".join(f"{g.name}={g.length}" for g in m.layout) + f"; threads {torch.get_num_threads()}")
    rows = ours(args.repeats)
    rows["fast-wam train step (B=8)"] = train_step_ours(args.repeats)
    rows.update(lerobot(args.repeats))
    for k, v in rows.items():
        print(f"{k:<32} {v:9.1f} ms")
    for p in ("fast-wam", "fast-wam compiled"):
        print(f"{p} replan / lerobot fastwam replan: {rows[p] / rows['lerobot fastwam replan']:.2f}")
    print(f"KV-cache speed-up over recomputing the video each step: {rows['fast-wam uncached'] / rows['fast-wam']:.2f}x")
