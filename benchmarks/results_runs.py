#!/usr/bin/env python
"""Every run behind docs/results.md, at one wall-clock training budget, resumable.

    .venv/bin/python benchmarks/results_runs.py [--seeds 0 1 2] [--out runs/results] [--stage all]

Stages (each skips what already exists, so rerun after an interruption):

1. **data**: the demo dataset and its held-out build (rollout seed 1000, 3 episodes per task).
2. **mt-wam**: the default preset at 800 steps × 16 (``make demo``'s budget), one run per seed.
   Its mean training time per run (teacher cache warm: seeds after the first) is the budget *B*.
3. **fast-wam**: a 60-step probe measures its steady steps/s; each seed then trains
   ``round(B × steps/s)`` steps, so both presets get the same wall-clock time.
4. **peers**: ACT and Diffusion Policy through lerobot's trainer (``scripts/train_peers.py``) with
   both cores (the machine is theirs, as it is the WAMs'), their steps set from a probe to *B*.
   Diffusion Policy is trained in the recipe variants of ``DIFFUSION_VARIANTS``; each is checked
   open-loop on the held-out episodes against the mean-action predictor, and the best one that beats
   it enters the table (none: the table says so).
5. **eval**: ``wamkit eval`` clean (5 tasks × 10 episodes) and robustness (7 axes × levels 1, 3 ×
   5 tasks × 3 episodes), 150 steps max, 2 workers × 1 thread, for every policy.
6. **world**: ``benchmarks/world_model.py`` on the last checkpoint of every WAM run.
7. **table**: ``benchmarks/results_table.py`` over the seeds (pooled per preset).

Everything it measured goes to ``<out>/budget.json`` and the stage logs to ``<out>/logs/``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
WAMKIT = str(BIN / "wamkit")
STEPS_DEFAULT = 800
PROBE_STEPS = 60
EVAL = ["--max-steps", "150", "--workers", "2", "--threads", "1", "--videos", "1"]
# Diffusion Policy recipes for a minutes-long CPU budget (see the docstring of scripts/train_peers.py
# for the base recipe): one observation frame halves the ResNet work, so twice the steps fit; a
# higher lr for the short schedule; x0 ("sample") or ε prediction.
DIFFUSION_VARIANTS: dict[str, list[str]] = {
    "diffusion-sample": ["--policy.n_obs_steps=1", "--policy.drop_n_last_frames=8", "--policy.prediction_type=sample",
                         "--policy.optimizer_lr=5e-4"],
    "diffusion-eps": ["--policy.n_obs_steps=1", "--policy.drop_n_last_frames=8", "--policy.prediction_type=epsilon",
                      "--policy.optimizer_lr=5e-4"],
}


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(cmd: list[str], logfile: Path) -> float:
    logfile.parent.mkdir(parents=True, exist_ok=True)
    log(" ".join(cmd))
    t0 = time.perf_counter()
    with open(logfile, "a") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def steps_per_s(logfile: Path, skip_first: bool = True) -> float:
    """Mean of the trainer's logged 'N steps/s' windows (the first window, with start-up, left out)."""
    rates = [float(x) for x in re.findall(r"([0-9.]+) steps/s", logfile.read_text())]
    rates = rates[1:] if skip_first and len(rates) > 1 else rates
    return sum(rates) / len(rates)


def train_wam(preset: str, name: str, out: Path, seed: int, steps: int, extra: list[str] = ()) -> float | None:
    run_dir = out / name
    if (run_dir / "checkpoints" / f"{steps:07d}").exists():
        return None
    cmd = [WAMKIT, "train", "--preset", preset, "--set", f"train.run_dir={out}", "--set", f"train.name={name}",
           "--set", f"train.seed={seed}", "--set", f"train.steps={steps}", *extra]
    return run(cmd, out / "logs" / f"{name}.log")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "results")
    ap.add_argument("--stage", default="all", choices=["all", "data", "mt-wam", "fast-wam", "peers", "eval", "world",
                                                        "table"])
    a = ap.parse_args(argv)
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    bfile = out / "budget.json"
    budget = json.loads(bfile.read_text()) if bfile.exists() else {}

    def save() -> None:
        bfile.write_text(json.dumps(budget, indent=2) + "\n")

    want = lambda s: a.stage in ("all", s)  # noqa: E731
    if want("data"):
        run([WAMKIT, "data", "demo"], out / "logs" / "data.log")
        run([WAMKIT, "data", "demo", "--seed", "1000", "--episodes", "3"], out / "logs" / "data.log")  # held-out
    if want("mt-wam"):
        for s in a.seeds:
            name = f"mt-wam-s{s}"
            wall = train_wam("mt-wam", name, out, s, STEPS_DEFAULT)
            if wall is not None:
                budget.setdefault("mt-wam", {})[name] = {"steps": STEPS_DEFAULT, "wall_s": round(wall, 1),
                                                         "steps_per_s": round(steps_per_s(out / "logs" / f"{name}.log"), 3)}
                save()
    warm = [v for k, v in budget["mt-wam"].items() if k != f"mt-wam-s{a.seeds[0]}"] or list(budget["mt-wam"].values())
    budget["budget_s"] = round(sum(STEPS_DEFAULT / v["steps_per_s"] for v in warm) / len(warm), 1)
    save()
    B = budget["budget_s"]
    if want("fast-wam"):
        if "fast-wam-probe" not in budget:
            probe = out / "logs" / "fast-wam-probe.log"
            run([WAMKIT, "train", "--preset", "fast-wam", "--set", f"train.run_dir={out / 'probe'}", "--set",
                 "train.name=fast-wam", "--set", "train.log_every=20", "--set", f"train.steps={PROBE_STEPS}"], probe)
            budget["fast-wam-probe"] = {"steps_per_s": round(steps_per_s(probe), 3)}
            save()
        steps = int(round(B * budget["fast-wam-probe"]["steps_per_s"], -1))
        for s in a.seeds:
            name = f"fast-wam-s{s}"
            wall = train_wam("fast-wam", name, out, s, steps)
            if wall is not None:
                budget.setdefault("fast-wam", {})[name] = {"steps": steps, "wall_s": round(wall, 1),
                                                           "steps_per_s": round(steps_per_s(out / "logs" / f"{name}.log"), 3)}
                save()
    peers_dir = out / "peers"
    tp = [str(BIN / "python"), str(ROOT / "scripts" / "train_peers.py")]
    sys.path.insert(0, str(ROOT))
    from wamkit.runtime.data.demo import default_demo_root
    from wamkit.runtime.imagine import HELDOUT_EPISODES, HELDOUT_SEED

    heldout = str(default_demo_root(seed=HELDOUT_SEED, episodes=HELDOUT_EPISODES))
    if want("peers"):
        variants = {"act": ("act", [])} | {k: ("diffusion", v) for k, v in DIFFUSION_VARIANTS.items()}
        for name, (policy, extra) in variants.items():
            key = f"{name}-probe"
            if key not in budget:
                pdir = peers_dir / "probe" / name
                subprocess.run(["rm", "-rf", str(pdir)], check=True)
                run(tp + ["--policy", policy, "--output-dir", str(pdir), "--steps", "40", "--save-freq", "0", "--log-freq", "10",
                          "--threads", "0", "--quiet", "--", *extra], out / "logs" / f"{key}.log")
                summ = json.loads((pdir / "peer_summary.json").read_text())
                upd = [e["updt_s"] + e.get("data_s", 0.0) for e in summ["loss_curve"][1:]]
                budget[key] = {"s_per_step": round(sum(upd) / len(upd), 4)}
                save()
            steps = int(round(B / budget[key]["s_per_step"], -1))
            pdir = peers_dir / name
            if not (pdir / "peer_summary.json").exists():
                subprocess.run(["rm", "-rf", str(pdir)], check=True)
                wall = run(tp + ["--policy", policy, "--output-dir", str(pdir), "--steps", str(steps), "--threads", "0",
                                 "--quiet", "--", *extra], out / "logs" / f"{name}.log")
                budget.setdefault("peers", {})[name] = {"steps": steps, "wall_s": round(wall, 1), "extra": extra}
                save()
            if "check" not in budget["peers"].get(name, {}):
                res = subprocess.run(tp + ["check", str(pdir), "--dataset-root", heldout, "--threads", "2"],
                                     capture_output=True, text=True, check=True, cwd=ROOT).stdout
                budget["peers"][name]["check"] = json.loads(res[res.index("{"):])
                save()
    policies: dict[str, list[str]] = {}
    for k in ("mt-wam", "fast-wam"):
        policies[k] = sorted(budget.get(k, {}))
    for name, p in budget.get("peers", {}).items():
        c = p.get("check", {})
        if name == "act" or c.get("mae", 9) < c.get("mae_mean_action", 0):
            policies.setdefault(name.split("-")[0], []).append(name)
    # the best diffusion variant (lowest held-out MAE among those beating the mean) stands for the policy
    if len(policies.get("diffusion", [])) > 1:
        policies["diffusion"] = [min(policies["diffusion"], key=lambda n: budget["peers"][n]["check"]["mae"])]
    budget["table_policies"] = policies
    save()
    if want("eval"):
        for runs in policies.values():
            for name in runs:
                ckpt = out / name if (out / name).exists() else peers_dir / name
                ev = out / "eval" / name
                run([WAMKIT, "eval", "--checkpoint", str(ckpt), "--episodes", "10", *EVAL, "--out", str(ev)],
                    out / "logs" / f"eval-{name}.log")
                run([WAMKIT, "eval", "--checkpoint", str(ckpt), "--suite", "robustness", "--levels", "1", "3",
                     "--episodes", "3", *EVAL, "--out", str(ev)], out / "logs" / f"eval-{name}.log")
    if want("world"):
        wams = [str(out / n) for k in ("mt-wam", "fast-wam") for n in policies[k]]
        run([str(BIN / "python"), str(ROOT / "benchmarks" / "world_model.py"), *wams, "--last", "--json",
             str(out / "world_model.json")], out / "logs" / "world.log")
    if want("table"):
        args = [f"{k}=" + ",".join(str(out / "eval" / n) for n in v) for k, v in policies.items() if v]
        run([str(BIN / "python"), str(ROOT / "benchmarks" / "results_table.py"), *args, "--out",
             str(out / "table.md")], out / "logs" / "table.log")
    return 0


if __name__ == "__main__":
    sys.exit(main())
