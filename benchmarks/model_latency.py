"""Inference latency per replan and training-step time at the CPU default size, for
wamkit's presets and for lerobot's Fast-WAM port at identical dimensions, in one run.

    .venv/bin/python benchmarks/model_latency.py [--repeats 5]

Replan = observation latents → 10-step action chunk (batch 1). "uncached" recomputes the
reference-frame tokens in every denoising step (what the KV cache saves); "regions" compiles each
transformer block on its own (``train.compile``); "sampler" compiles the prefill and one denoising
step as whole graphs (``wamkit eval --compile``, :func:`wamkit.runtime.compiled.compile_sampler`);
both timed after compiling, with the aten calls one replan makes (torch profiler) and the compile
time. Training step = forward + backward of the video and action flow losses (batch 8).
"""

from __future__ import annotations

import argparse
import statistics
import time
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


def ours(repeats: int, fns: dict) -> dict[str, float]:
    """Replan functions of wamkit's presets into ``fns`` (timed later, interleaved with lerobot's);
    the ones that are not compared (joint, IDM, uncached) are timed here."""
    out = {}
    for preset in ("fast-wam", "fast-wam-joint", "fast-wam-idm", "mt-wam"):
        torch.manual_seed(0)
        model = WorldActionModel(resolve(preset)).eval()
        b = inputs(model, 1)
        ref = b["latents"][:, :, :1]
        run = lambda model=model: model.sample_actions(ref, b["text"], b["proprio"], steps=10)  # noqa: E731
        if preset not in ("fast-wam", "mt-wam"):
            with torch.no_grad():
                out[preset] = timed(run, repeats)
            continue
        fns[preset] = run
        ops[preset] = aten_calls(run)
        ctx = model.context(b["text"], b["proprio"])
        gflop[preset] = (flop_count(run), flop_count(lambda: model.prefill(ref, ctx)))
        if preset == "fast-wam":
            inf = model.inference_layout()
            ctx = model.context(b["text"], b["proprio"])
            with torch.no_grad():
                out["fast-wam uncached"] = timed(lambda: model.action_flow.sample(
                    lambda a, t: model.velocities_full(ref, None, None, a, t, ctx, layout=inf)[1],
                    torch.randn(1, model.asm.geometry.action_horizon, model.asm.geometry.action_dim), 10), repeats)
        for variant, fn in (("regions", compiled.compile_regions), ("sampler", compiled.compile_sampler)):
            torch.manual_seed(0)
            m = WorldActionModel(resolve(preset)).eval()
            fn(m, "cpu")
            run_c = lambda m=m: m.sample_actions(ref, b["text"], b["proprio"], steps=10)  # noqa: E731
            t0 = time.perf_counter()
            with torch.no_grad():
                run_c()
                run_c()  # the sampler: eager once (the memos), then compiled
            compile_s[f"{preset} {variant}"] = time.perf_counter() - t0
            fns[f"{preset} {variant}"] = run_c
            ops[f"{preset} {variant}"] = aten_calls(run_c)
    return out


def interleaved(fns: dict, rounds: int) -> dict[str, float]:
    """Median ms of each function over ``rounds`` rounds that call every function once in turn
    (so a change of the machine's speed hits every variant alike); two warm-up rounds."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    with torch.no_grad():
        for r in range(rounds + 2):
            for k, fn in fns.items():
                t0 = time.perf_counter()
                fn()
                if r >= 2:
                    times[k].append((time.perf_counter() - t0) * 1000)
    return {k: statistics.median(v) for k, v in times.items()}


ops: dict[str, int] = {}
compile_s: dict[str, float] = {}
gflop: dict[str, tuple[float, float]] = {}  # preset -> (replan, its prefill) GFLOP


def flop_count(fn) -> float:
    """GFLOP of one ``fn()`` (torch's FlopCounterMode: matmuls and attention, 2 per multiply-add)."""
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as fc:
        fn()
    return fc.get_total_flops() / 1e9


def aten_calls(fn) -> int:
    """aten operator calls of one ``fn()`` (torch profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with torch.no_grad(), profile(activities=[ProfilerActivity.CPU]) as prof:
        fn()
    return sum(e.count for e in prof.key_averages() if e.key.startswith("aten::"))


def train_step_ours(repeats: int) -> float:
    model = WorldActionModel(resolve("fast-wam")).train()
    batch = inputs(model, 8)

    def step():
        model.zero_grad(set_to_none=True)
        model.losses(batch)[0].backward()

    return timed(step, repeats)


def lerobot(repeats: int, fns: dict) -> dict[str, float]:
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

    mot.eval()
    fns["lerobot fastwam replan"] = replan
    ops["lerobot fastwam replan"] = aten_calls(replan)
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

    mot.train()
    out = {"lerobot fastwam train step": timed(step, repeats)}
    mot.eval()
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=9, help="timed rounds (replans interleaved across variants)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    cfg = resolve("fast-wam")
    m = WorldActionModel(cfg)
    print(f"CPU default: dims {cfg.model.dims.model_dump()}; tokens "
          + ", ".join(f"{g.name}={g.length}" for g in m.layout) + f"; threads {torch.get_num_threads()}")
    fns: dict = {}
    rows = ours(args.repeats, fns)
    rows["fast-wam train step (B=8)"] = train_step_ours(args.repeats)
    rows.update(lerobot(args.repeats, fns))
    rows.update(interleaved(fns, args.repeats))
    for k, v in rows.items():
        extra = f"  ({ops[k]} aten calls)" if k in ops else ""
        extra += f"  (compiled in {compile_s[k]:.0f} s)" if k in compile_s else ""
        print(f"{k:<32} {v:9.1f} ms{extra}")
    for p in ("fast-wam", "fast-wam regions", "fast-wam sampler"):
        print(f"{p} replan / lerobot fastwam replan: {rows[p] / rows['lerobot fastwam replan']:.2f}")
    for v in ("", " regions", " sampler"):
        print(f"mt-wam{v} / fast-wam{v}: {rows['mt-wam' + v] / rows['fast-wam' + v]:.3f}")
    for k, (total, pre) in gflop.items():
        print(f"{k} replan: {total:.3f} GFLOP (prefill {pre:.3f}, 10 action steps {total - pre:.3f})")
    print(f"mt-wam / fast-wam in FLOPs: {gflop['mt-wam'][0] / gflop['fast-wam'][0]:.2f} "
          f"(prefill {gflop['mt-wam'][1] / gflop['fast-wam'][1]:.2f})")
    print(f"KV-cache speed-up over recomputing the video each step: {rows['fast-wam uncached'] / rows['fast-wam']:.2f}x")
