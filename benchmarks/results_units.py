#!/usr/bin/env python
"""The units of the results page: one markdown row per committed unit, and the
``results_table.py`` command that pools them per policy (docs/results.md, "New runs").

    .venv/bin/python benchmarks/results_units.py [--results benchmarks/results] [--run]

A unit is a folder of ``--results`` with ``episodes.jsonl`` and ``train.json`` (written by
``benchmarks/results_runs.py``); ``old-budget/`` is left out. Units named ``<policy>-s<seed>`` (and
a peer's seed-0 unit, named ``<policy>``) pool under ``<policy>``, seed order kept, so paired tests
pair run i with run i. ``--run`` also runs the command and prints its tables.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path


from results_runs import ABLATIONS, AUGMENTED, BUDGET_POLICIES, BUDGET_SCALES, DIFFUSION_VARIANTS, PEER_AUGMENTED  # noqa: E402
from results_table import _rate, episodes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# table order (the pipeline's policies); a policy not named here comes after, alphabetically
ORDER = ["expert", "mt-wam", "fast-wam", "act", *DIFFUSION_VARIANTS, *ABLATIONS, *AUGMENTED, *PEER_AUGMENTED,
         *(f"{p}-x{k}" for k in BUDGET_SCALES for p in BUDGET_POLICIES)]
BY_AXIS = [("mt-wam", "fast-wam"), ("fast-wam", "act"), ("mt-wam", "act"), ("mt-wam", "diffusion-sample"),
           ("fast-wam", "diffusion-sample")] + [("mt-wam", a) for a in ABLATIONS] + [
    ("mt-wam-augment", "mt-wam"), ("fast-wam-augment", "fast-wam"), ("mt-wam-augment", "fast-wam-augment"),
    ("mt-wam-augment", "diffusion-sample"), ("fast-wam-augment", "diffusion-sample"),
    ("diffusion-sample-augment", "diffusion-sample"), ("fast-wam-augment", "diffusion-sample-augment"),
    ("mt-wam-augment", "diffusion-sample-augment")] + [
    (f"{p}-x{k}", f"{p}-x1") for k in BUDGET_SCALES if k != 1 for p in BUDGET_POLICIES] + [
    (f"{a}-x{k}", f"{b}-x{k}") for k in BUDGET_SCALES for a, b in [("mt-wam", "fast-wam"), ("mt-wam", "diffusion-sample"),
                                                                  ("fast-wam", "diffusion-sample")]]


def policy_of(unit: str) -> str:
    return re.sub(r"-s\d+$", "", unit)


def _seed(unit: str) -> int:
    m = re.search(r"-s(\d+)$", unit)
    return int(m.group(1)) if m else 0


def units(results: Path) -> dict[str, list[str]]:
    """Policy → its unit names, seed order, policies in ``ORDER``."""
    found = [p.name for p in results.iterdir() if p.is_dir() and p.name != "old-budget"
             and (p / "episodes.jsonl").is_file() and (p / "train.json").is_file()]
    groups: dict[str, list[str]] = {}
    for u in sorted(found, key=_seed):
        groups.setdefault(policy_of(u), []).append(u)
    rank = lambda p: (ORDER.index(p) if p in ORDER else len(ORDER), p)  # noqa: E731
    return {p: groups[p] for p in sorted(groups, key=rank)}


def row(results: Path, unit: str) -> str:
    """One markdown row: unit, date, steps × batch (wall-clock), final losses or the peer's check, eval."""
    t = json.loads((results / unit / "train.json").read_text())
    eps = episodes(results / unit)
    clean = [e for e in eps if e["cell"] == "clean"]
    pert = [e for e in eps if e["cell"] != "clean"]
    minutes = f"{t['eval_s'] / 60:.0f} min: " if t.get("eval_s") else ""
    ev = f"{minutes}{_rate(clean)} clean, {_rate(pert)} perturbed"
    if "steps" not in t:
        return f"| `{unit}` | {t.get('policy', '–')} | – | – | {ev} |"
    steps = f"{t['steps']} × {t['batch_size']}" + (f" ({t['wall_s']:.0f} s)" if t.get("wall_s") else "")
    if "final_losses_mean_last_50" in t:
        losses = t["final_losses_mean_last_50"]
        fit = ", ".join(f"{k.split('/', 1)[1]} {v:.2f}" if v >= 1 else f"{k.split('/', 1)[1]} {v:.3f}"
                        for k, v in losses.items() if "/" in k)
    else:
        h = t["heldout_open_loop"]
        fit = f"loss {t['final_loss']}; held-out open-loop MAE {h['mae']:.3f} (mean action {h['mae_mean_action']:.3f})"
    return f"| `{unit}` | {t.get('date', '–')} | {steps} | {fit} | {ev} |"


def table_args(results: Path, groups: dict[str, list[str]]) -> list[str]:
    rel = results.resolve().relative_to(ROOT) if results.resolve().is_relative_to(ROOT) else results
    args = [f"{'expert (oracle)' if p == 'expert' else p}=" + ",".join(f"{rel}/{u}" for u in us)
            for p, us in groups.items()]
    for a, b in BY_AXIS:
        if a in groups and b in groups:
            args += ["--by-axis", f"{a},{b}"]
    return args


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--run", action="store_true", help="also run results_table.py and print its tables")
    a = ap.parse_args(argv)
    groups = units(a.results)
    print("| unit | trained | steps × batch (training wall-clock) | final losses (mean of the last 50 steps) / "
          "peers' check | eval (260 episodes) |\n|---|---|---|---|---|")
    for us in groups.values():
        for u in us:
            print(row(a.results, u))
    args = table_args(a.results, groups)
    print("\n.venv/bin/python benchmarks/results_table.py " + " ".join(f'"{x}"' if " " in x else x for x in args))
    if a.run:
        print()
        sys.stdout.flush()
        subprocess.run([sys.executable, str(ROOT / "benchmarks" / "results_table.py"), *args], check=True, cwd=ROOT)
    return 0


if __name__ == "__main__":
    sys.exit(main())
