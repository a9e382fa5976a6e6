#!/usr/bin/env python
"""Sustained training speed of several presets on this machine, measured interleaved, through the
real ``wamkit train`` path (data pipeline, teachers, codec, optimiser) — what an equal wall-clock
budget must be computed from.

    MUJOCO_GL=egl .venv/bin/python benchmarks/train_rates.py [--presets mt-wam fast-wam ...] \
        [--steps 140] [--rounds 2] [--out benchmarks/results/train_rates.json]

Each round trains every preset ``--steps`` steps, one after another with no idle gap; the order
reverses each round (A B C, C B A, …) so a slow drift of the machine's speed (a VM's CPU credit,
a neighbour) falls on every preset alike. A run's rate is the median of the trainer's logged
``steps/s`` windows (10 steps each) after step 40 (start-up and the first windows left out). The
result per preset: every round's rate, their median, the ratio to the first preset's, and the
steps that give the same wall-clock as ``--base-steps`` of the first preset. Needs quiet cores:
pause other work while it runs.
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=PRESETS, help="the first is the reference")
    ap.add_argument("--steps", type=int, default=140)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--base-steps", type=int, default=800, help="the reference preset's budget in steps")
    ap.add_argument("--out", type=Path)
    a = ap.parse_args(argv)
    if a.steps <= SKIP + WINDOW:
        ap.error(f"--steps must exceed {SKIP + WINDOW} (the measured windows end after step {SKIP})")
    rates: dict[str, list[float]] = {p: [] for p in a.presets}
    walls: dict[str, list[float]] = {p: [] for p in a.presets}
    with tempfile.TemporaryDirectory(prefix="wamkit-rates-") as tmp:
        for r in range(a.rounds):
            order = a.presets if r % 2 == 0 else a.presets[::-1]
            for p in order:
                rate, wall = measure(p, a.steps, Path(tmp), f"{p}-r{r}")
                rates[p].append(rate)
                walls[p].append(wall)
                print(f"round {r}: {p:32s} {rate:.3f} steps/s ({wall:.0f} s for {a.steps} steps)", flush=True)
    ref = statistics.median(rates[a.presets[0]])
    rows = {p: {"rates": [round(x, 3) for x in rates[p]], "median": round(statistics.median(rates[p]), 3),
                "ratio": round(statistics.median(rates[p]) / ref, 3),
                "equal_wall_steps": int(round(a.base_steps * statistics.median(rates[p]) / ref, -1)),
                "command_wall_s": [round(w, 1) for w in walls[p]]} for p in a.presets}
    result = {"date": time.strftime("%Y-%m-%d %H:%M"), "steps": a.steps, "rounds": a.rounds, "window": WINDOW,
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
