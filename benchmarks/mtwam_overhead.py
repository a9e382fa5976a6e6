"""What MT-WAM's branch costs at inference, against Fast-WAM at the same size.

    .venv/bin/python benchmarks/mtwam_overhead.py [--rounds 30] [--flops]

Latency: replans (observation latents → 10-step action chunk, batch 1, KV-cached) of the
``fast-wam`` and ``mt-wam`` presets at the CPU default size, timed **interleaved** (A, B, A,
B, ...) so both see the same machine load; the median of the per-round ratios is reported
with each median. Split into the prefill (video trunk + branch fill the KV caches once) and
the 10 action-expert steps. ``--flops`` adds the analytic count at paper size (meta device).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from model_latency import inputs  # noqa: E402

from wamkit.core.config.presets import resolve  # noqa: E402
from wamkit.runtime.wam import WorldActionModel  # noqa: E402


def _clock(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1000


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--flops", action="store_true")
    args = ap.parse_args()
    fns = {}
    for preset in ("fast-wam", "mt-wam"):
        model = WorldActionModel(resolve(preset)).eval()
        b = inputs(model, 1)
        ref = b["latents"][:, :, :1]
        ctx = model.context(b["text"], b["proprio"])

        def replan(m=model, r=ref, b=b):
            return m.sample_actions(r, b["text"], b["proprio"], steps=10)

        def prefill(m=model, r=ref, c=ctx):
            return m.prefill(r, c)

        fns[preset] = (replan, prefill, model)
    times = {p: {"replan": [], "prefill": []} for p in fns}
    with torch.no_grad():
        for p, (replan, prefill, _) in fns.items():
            replan(), prefill()  # warm-up
        for _ in range(args.rounds):
            for p, (replan, prefill, _) in fns.items():
                times[p]["replan"].append(_clock(replan))
                times[p]["prefill"].append(_clock(prefill))
    med = {p: {k: statistics.median(v) for k, v in t.items()} for p, t in times.items()}
    ratio = statistics.median(b / a for a, b in zip(times["fast-wam"]["replan"], times["mt-wam"]["replan"]))
    print(f"{'preset':<10} {'replan ms':>10} {'prefill ms':>11} {'10 steps ms':>12}  inference tokens")
    for p, m in med.items():
        model = fns[p][2]
        groups = ", ".join(f"{g.name} {g.length}" for g in model.inference_layout())
        print(f"{p:<10} {m['replan']:>10.1f} {m['prefill']:>11.1f} {m['replan'] - m['prefill']:>12.1f}  {groups}")
    print(f"mt-wam / fast-wam replan latency: {ratio:.3f} (median of {args.rounds} interleaved rounds; "
          f"paper: 1.058)")
    if args.flops:
        from flops import replan_flops

        fw, _ = replan_flops("fast-wam")
        mt, _ = replan_flops("mt-wam")
        print(f"paper size, DiT experts only: fast-wam {fw:.2f}, mt-wam {mt:.2f} TFLOPs/replan "
              f"(+{100 * (mt / fw - 1):.1f} %; paper 3.74 -> 5.14, +37.6 %)")


if __name__ == "__main__":
    main()
