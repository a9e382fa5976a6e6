#!/usr/bin/env python
"""Sustained training speed of several presets on this machine, measured interleaved, through the
real ``wamkit train`` path (data pipeline, teachers, codec, optimiser) — what an equal wall-clock
budget must be computed from.

    MUJOCO_GL=egl .venv/bin/python benchmarks/train_rates.py [--presets mt-wam fast-wam ...] \
        [--peers act diffusion-sample] [--steps 140] [--rounds 2] [--out benchmarks/results/train_rates.json]

Each round trains every preset ``--steps`` steps, one after another with no idle gap; the order
reverses each round (A B C, C B A, …) so a slow drift of the machine's speed (a VM's CPU credit,
a neighbour) falls on every preset alike. A run's rate is the median of the trainer's logged
``steps/s`` windows (10 steps each) after step 40 (start-up and the first windows left out). The
result per preset: every round's rate, their median, the ratio to the first preset's, and the
steps that give the same wall-clock as ``--base-steps`` of the first preset. ``--peers`` adds the
lerobot policies of ``benchmarks/results_runs.py`` (ACT, the Diffusion Policy recipes), trained
through ``scripts/train_peers.py`` with both cores as their units are; a peer's rate is 1 / the
median of lerobot's logged ``updt_s + data_s`` after step 20. Needs quiet cores: pause other work
while it runs.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WAMKIT = str(Path(sys.executable).parent / "wamkit")
PRESETS = ["mt-wam", "fast-wam", "mt-wam-no-features", "mt-wam-actions-read-features", "mt-wam-branch-m5",
           "mt-wam-branch-m20"]
WINDOW = 10
SKIP = 40


def window_rates(log: str, skip: int = SKIP) -> list[float]:
    """The logged ``steps/s`` of the windows that end after step ``skip``."""
    found = re.findall(r"step (\d+)/\d+ \|.*?\| ([0-9.]+) steps/s \|", log)
    return [float(r) for k, r in found if int(k) > skip]


def measure(preset: str, steps: int, run_dir: Path, name: str) -> tuple[float, float]:
    """Train ``preset`` for ``steps`` steps; (median window rate, wall seconds of the whole command)."""
    t0 = time.perf_counter()
    out = subprocess.run([WAMKIT, "train", "--preset", preset, "--set", f"train.run_dir={run_dir}", "--set",
                          f"train.name={name}", "--set", f"train.steps={steps}", "--set", f"train.log_every={WINDOW}"],
                         capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise SystemExit(f"train_rates: {preset} failed (exit {out.returncode}):\n{out.stderr[-2000:]}")
    rates = window_rates(out.stdout + out.stderr)
    if not rates:
        raise SystemExit(f"train_rates: no steps/s windows after step {SKIP} in {preset}'s log (--steps too small?)")
    shutil.rmtree(run_dir / name, ignore_errors=True)
    return statistics.median(rates), wall


def measure_peer(name: str, steps: int, run_dir: Path) -> tuple[float, float]:
    """Train the peer ``name`` (``results_runs``' recipe) ``steps`` steps; (steps/s, wall seconds)."""
    from results_runs import PEER_RECIPES

    policy, extra = ("act", []) if name == "act" else ("diffusion", PEER_RECIPES[name])
    out = run_dir / name
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "train_peers.py"), "--policy", policy, "--output-dir",
                           str(out), "--steps", str(steps), "--save-freq", "0", "--log-freq", str(WINDOW), "--threads",
                           "0", "--quiet", "--", *extra], capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"train_rates: peer {name} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}")
    curve = json.loads((out / "peer_summary.json").read_text())["loss_curve"]
    per_step = [e["updt_s"] + e.get("data_s", 0.0) for e in curve if e["step"] > 20]
    if not per_step:
        raise SystemExit(f"train_rates: no logged steps after step 20 in {out / 'peer_summary.json'}")
    shutil.rmtree(out, ignore_errors=True)
    return 1.0 / statistics.median(per_step), wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=PRESETS, help="the first is the reference")
    ap.add_argument("--peers", nargs="*", default=[], help="lerobot peers: act, diffusion-sample, diffusion-eps, diffusion-sample-augment")
    ap.add_argument("--peer-steps", type=int, default=60)
    ap.add_argument("--steps", type=int, default=140)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--base-steps", type=int, default=800, help="the reference preset's budget in steps")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.steps <= SKIP + WINDOW:
        ap.error(f"--steps must exceed {SKIP + WINDOW} (the measured windows end after step {SKIP})")
    names = a.presets + a.peers
    rates: dict[str, list[float]] = {p: [] for p in names}
    walls: dict[str, list[float]] = {p: [] for p in names}
    with tempfile.TemporaryDirectory(prefix="wamkit-rates-") as tmp:
        for r in range(a.rounds):
            order = names if r % 2 == 0 else names[::-1]
            for p in order:
                rate, wall = (measure_peer(p, a.peer_steps, Path(tmp)) if p in a.peers
                              else measure(p, a.steps, Path(tmp), f"{p}-r{r}"))
                rates[p].append(rate)
                walls[p].append(wall)
                n = a.peer_steps if p in a.peers else a.steps
                print(f"round {r}: {p:32s} {rate:.3f} steps/s ({wall:.0f} s for {n} steps)", flush=True)
    ref = statistics.median(rates[a.presets[0]])
    rows = {p: {"rates": [round(x, 3) for x in rates[p]], "median": round(statistics.median(rates[p]), 3),
                "ratio": round(statistics.median(rates[p]) / ref, 3),
                "equal_wall_steps": int(round(a.base_steps * statistics.median(rates[p]) / ref, -1)),
                "command_wall_s": [round(w, 1) for w in walls[p]]} for p in names}
    result = {"date": time.strftime("%Y-%m-%d %H:%M"), "steps": a.steps, "peer_steps": a.peer_steps, "rounds": a.rounds, "window": WINDOW,
              "skip": SKIP, "reference": a.presets[0], "base_steps": a.base_steps, "presets": rows}
    print(f"\n{'preset':32s} {'median steps/s':>15s} {'ratio':>7s} {'equal-wall steps':>17s}")
    for p, row in rows.items():
        print(f"{p:32s} {row['median']:15.3f} {row['ratio']:7.3f} {row['equal_wall_steps']:17d}")
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
