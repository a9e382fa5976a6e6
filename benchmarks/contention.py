"""Training under CPU contention: step time of the CPU-default ``mt-wam`` training step alone,
beside one and beside three other torch jobs that use their default threads, for wamkit's
thread policy and for torch's defaults, in one run.

    .venv/bin/python benchmarks/contention.py [--steps 6] [--others 0 1 3]

Each measurement is a fresh process (the OpenMP settings are read when libgomp loads) running
forward + backward + AdamW on one batch of 8 (model only: the data pipeline is not what
contends). The other jobs are plain ``python -c`` loops of 384² matmuls with torch's default
threads and spin settings, started before the measured process. Reported: the median step over
``--steps`` timed steps after two warm-up steps, and the slowdown against the same variant alone
and against the torch default alone (fair sharing of the cores beside one job would be 2×).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HOG = "import torch\na = torch.randn(384, 384)\nwhile True:\n    a = (a @ a).tanh()\n"
CLEAN = {k: v for k, v in os.environ.items() if k not in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
# variant -> (environment additions, intra-op threads or None for the policy's choice)
VARIANTS = {
    "torch default (2 threads, default spin)": ({}, 0),
    "wamkit policy (train.threads: 0)": ({"WAMKIT_POLICY": "1"}, None),
    "1 thread, default spin": ({}, 1),
    "2 threads, OMP_WAIT_POLICY=passive": ({"OMP_WAIT_POLICY": "PASSIVE"}, 0),
}


def child(steps: int, threads: int | None, policy: bool) -> None:
    if policy:
        from wamkit.runtime.threads import bound_spinning

        bound_spinning()  # what the wamkit command does before torch loads
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from model_helpers import tiny_batch

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.threads import configure
    from wamkit.runtime.wam import WorldActionModel

    governor = None
    if policy:
        from wamkit.runtime.threads import ThreadGovernor

        info = configure(threads)
        governor = ThreadGovernor(info["threads"]) if threads is None else None  # train.threads: 0
    else:
        if threads:
            torch.set_num_threads(threads)
        info = {"threads": torch.get_num_threads(), "gomp_spincount": os.environ.get("GOMP_SPINCOUNT")}
    torch.manual_seed(0)
    model = WorldActionModel(resolve("mt-wam", sets=["model.backbone.init=random", "model.action_expert.init=random"]))
    batch = tiny_batch(model, 8)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        loss, _ = model.losses(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()
        if governor is not None:
            governor.step()  # where the trainer calls it: after each optimizer step
        if i >= 2:
            times.append(time.perf_counter() - t0)
    if governor is not None:
        info.update(threads=governor.threads, changes=governor.changes)
    print(json.dumps({"step_s": statistics.median(times), **info}))


def measure(variant: str, others: int, steps: int) -> dict:
    extra, threads = VARIANTS[variant]
    hogs = [subprocess.Popen([sys.executable, "-c", HOG], env=CLEAN) for _ in range(others)]
    try:
        time.sleep(1.0 if others else 0)
        args = [sys.executable, __file__, "--child", "--steps", str(steps)]
        if threads is not None:
            args += ["--threads", str(threads)]
        if extra.get("WAMKIT_POLICY"):
            args += ["--policy"]
        env = {**CLEAN, **{k: v for k, v in extra.items() if k != "WAMKIT_POLICY"}}
        out = subprocess.run(args, env=env, capture_output=True, text=True, check=True, timeout=1800)
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--others", type=int, nargs="+", default=[0, 1, 3])
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--policy", action="store_true")
    a = ap.parse_args()
    if a.child:
        return child(a.steps, a.threads, a.policy)
    rows = {}
    for others in a.others:  # variants side by side at each load level
        for variant in VARIANTS:
            rows[variant, others] = measure(variant, others, a.steps)
            print(f"{variant:42s} beside {others}: {rows[variant, others]['step_s'] * 1000:7.0f} ms/step "
                  f"(threads {rows[variant, others]['threads']}, GOMP_SPINCOUNT "
                  f"{rows[variant, others].get('gomp_spincount') or 'unset'})", flush=True)
    base = rows.get(("torch default (2 threads, default spin)", 0))
    print(f"\ncores available: {os.cpu_count()} (affinity {len(os.sched_getaffinity(0))})")
    print(f"{'variant':42s} " + " ".join(f"beside {o}: x alone / x default-alone" for o in a.others if o))
    for variant in VARIANTS:
        alone = rows.get((variant, 0))
        cells = []
        for o in a.others:
            if o and alone and base:
                r = rows[variant, o]["step_s"]
                cells.append(f"{r / alone['step_s']:5.2f}x / {r / base['step_s']:5.2f}x".ljust(36))
        print(f"{variant:42s} " + " ".join(cells))


if __name__ == "__main__":
    main()
