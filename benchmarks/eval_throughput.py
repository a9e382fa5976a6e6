"""Closed-loop evaluation throughput: one episode at a time vs episodes in lockstep with batched
re-plans (``wamkit eval --batch``), lazy observations vs rendering every step (``--render``), same
checkpoint, same episodes, interleaved rounds.

    PYTHONPATH=. .venv/bin/python benchmarks/eval_throughput.py --checkpoint runs/mt-wam \
        --batches 1 8 --render lazy every-step --episodes 10 --expert --rounds 2

Defaults follow ``benchmarks/closed_loop.sh``: the 5 demo tasks, 2 workers x 1 torch thread,
max 150 steps, replan 8. Prints episodes/min, env steps/s and the mean re-plan call per setting
(median over rounds) and writes them as JSON with ``--json``. An untrained or weak checkpoint
fails its episodes, so every episode runs to ``--max-steps``: episodes/min is then the floor
for that step limit, env steps/s the comparable figure.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def one(checkpoint: str, batch: int, episodes: int, workers: int, max_steps: int, seed: int,
        render: str = "lazy", compile: bool = False) -> dict:
    from wamkit.runtime.eval.harness import DEFAULT_TASKS, EvalSpec, PolicySpec, evaluate

    spec = EvalSpec(tasks=tuple(DEFAULT_TASKS), episodes=episodes, max_steps=max_steps, videos=0, seed=seed)
    pol = (PolicySpec("expert", "", {}) if checkpoint == "expert"
           else PolicySpec("wamkit", str(Path(checkpoint).absolute()), {"replan": 8, **({"compile": True} if compile else {})}))
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        s = evaluate(pol, spec, Path(out) / "r", workers=workers, threads=1, log=lambda m: None, batch=batch,
                     render=render)
        wall = time.perf_counter() - t0
        recs = [json.loads(p.read_text()) for p in (Path(out) / "r" / "episodes").glob("*/*/*.json")]
    steps = sum(r["steps"] for r in recs)
    return {"episodes_per_min": 60 * len(recs) / wall, "steps_per_s": steps / wall, "success": s["clean"],
            "replan_call_ms": statistics.mean(r["latency_ms"]["replan_mean"] or 0.0 for r in recs),
            "mean_steps": steps / len(recs), "renders_per_step": sum(r.get("renders", 0) for r in recs) / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 4, 8])
    ap.add_argument("--render", nargs="+", default=["lazy"], choices=["lazy", "every-step"])
    ap.add_argument("--episodes", type=int, default=4, help="per task (default 4: 20 episodes)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=150)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--expert", action="store_true",
                    help="also time Meta-World's scripted expert (simulation alone, lazily nothing rendered: the floor)")
    ap.add_argument("--compile", action="store_true",
                    help="also the last batch size with the compiled sampler (wamkit eval --compile; its compile "
                         "time counts: reused from inductor's on-disk cache after the first run)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    settings = [(b, r) for r in args.render for b in args.batches]
    if args.compile:
        settings.append((args.batches[-1], "lazy+compile"))
    rows: dict = {s: [] for s in settings}
    for rnd in range(args.rounds):
        for b, r in settings:
            rows[b, r].append(one(args.checkpoint, b, args.episodes, args.workers, args.max_steps, 0,
                                  r.split("+")[0], compile=r.endswith("+compile")))
            print(f"round {rnd} batch {b} render {r}: {rows[b, r][-1]}", flush=True)
        if args.expert:
            rows.setdefault(("expert", "lazy"), []).append(one("expert", 1, args.episodes, args.workers, args.max_steps, 0))
            print(f"round {rnd} expert: {rows['expert', 'lazy'][-1]}", flush=True)
    out = {k: {m: statistics.median(x[m] for x in v) for m in v[0]} for k, v in rows.items()}
    base = out[settings[0]]["episodes_per_min"]
    print("| policy | batch | render | episodes/min | env steps/s | renders/step | re-plan call (ms) | mean steps | "
          "success | vs first |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for (b, r), m in out.items():
        who = "expert" if b == "expert" else "checkpoint"
        print(f"| {who} | {'' if b == 'expert' else b} | {r} | {m['episodes_per_min']:.1f} | {m['steps_per_s']:.0f} | "
              f"{m['renders_per_step']:.2f} | {m['replan_call_ms']:.1f} | {m['mean_steps']:.0f} | {m['success']:.2f} | "
              f"{m['episodes_per_min'] / base:.2f}x |")
    if args.json:
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                         "results": {f"{b}|{r}": m for (b, r), m in out.items()}}, indent=1))


if __name__ == "__main__":
    main()
