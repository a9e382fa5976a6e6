#!/usr/bin/env python
"""The LIBERO-Object results: the units of ``results_runs.py`` on the scripted LIBERO set, resumable.

    .venv/bin/wamkit data libero --out ~/.cache/wamkit/datasets/libero-object-scripted-128 --episodes 10
    .venv/bin/python benchmarks/libero_runs.py --dataset ~/.cache/wamkit/datasets/libero-object-scripted-128 \\
        [--only expert fast-wam-s0 fast-wam-x4-s0 diffusion-sample-x4 ...] [--episodes 5] [--first-episode 10]

The same units as the Meta-World page (``benchmarks/results_runs.py``: train, check, evaluate, copy
``episodes.jsonl`` and ``train.json``), written to ``benchmarks/results-libero/<unit>/``:

* **data**: the scripted expert's successful LIBERO-Object episodes (``wamkit data libero``: init
  states 0–9 of each of the 10 tasks, 128×128, lerobot's LIBERO layout), trained at the CPU default
  size through the overlay ``wamkit data inspect`` writes (both cameras at 64×64, 7-d actions,
  8-d state, 20 fps).
* **budget**: the WAMs get the Meta-World page's equal wall-clock steps (mt-wam 800 × 16, Fast-WAM
  1070: the LIBERO overlay's geometry, two 64×64 cameras and 16 actions, is the same token count);
  the peers' steps are probed on this set against mt-wam's rate logged here (they read the 128 × 128
  frames: ACT's lerobot step cost 3–5 s beside a test suite, several times its Meta-World step).
  The augmented presets (``fast-wam-augment``, ``mt-wam-augment``) get their Meta-World units'
  steps (``augment_rates.json``: augmentation encodes the latents every step).
  Probes want quiet cores; a unit records its own steps/s.
* **budget sweep**: ``<preset>-x<k>-s<seed>`` and ``<peer>-x<k>`` train ``k`` × those steps (the
  Meta-World page's budget units).
* **eval**: ``wamkit eval --env libero`` on the 10 LIBERO-Object tasks, ``--episodes`` each from
  held-out init states (``--first-episode``, default 10: the states after the recorded ones), the
  suite's 280-step budget, 2 workers × 1 thread; then the robustness suite's seven axes on LIBERO
  scenes at levels 1 and 3 (``--robust-episodes`` a task and cell, default 1).
* **peers**: ``scripts/train_peers.py`` on the same dataset; their open-loop check runs on the
  training set (there are no held-out LIBERO demonstrations).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path


import results_runs as rr  # noqa: E402

ROOT = rr.ROOT
RESULTS = ROOT / "benchmarks" / "results-libero"
REPO_ID = "wamkit/libero-scripted"  # what wamkit data libero writes
TASKS = [f"libero_object/{i}" for i in range(10)]


class LiberoPipeline(rr.Pipeline):
    def __init__(self, runs: Path, seeds: list[int], dataset: Path, episodes: int, first: int,
                 robust_episodes: int = 1) -> None:
        super().__init__(runs, seeds)
        self.dataset, self.episodes, self.first = dataset, episodes, first
        self.robust_episodes = robust_episodes
        self.heldout = str(dataset)  # no held-out LIBERO demonstrations: the peers' check runs on the training set
        self.overlay = runs / "libero-data.yaml"

    def budget(self, name: str, probed) -> int:
        """WAM presets: the Meta-World page's equal wall-clock steps (the same 64 × 64 token
        geometry). Peers: probed on this set (``probed()``: 50 lerobot-train steps against mt-wam's
        logged rate here), since they train on the dataset's 128 × 128 frames, which costs them
        several times their Meta-World step."""
        if name == "mt-wam" or name in rr.ABLATIONS:
            return rr.MT_STEPS
        # the presets, the no-world-model control, the augmented presets (their Meta-World units' steps)
        for rates in ("train_rates.json", "control_rates.json", "augment_rates.json"):
            path = ROOT / "benchmarks" / "results" / rates
            table = json.loads(path.read_text())["presets"] if path.is_file() else {}
            if name in table:
                return int(table[name]["equal_wall_steps"])
        return probed()

    def train_data(self) -> list[str]:
        if not self.overlay.is_file():  # the data overlay, from the dataset's metadata
            rr.run([rr.WAMKIT, "data", "inspect", str(self.dataset), "--repo-id", REPO_ID, "--write",
                    str(self.overlay)], self.logs / "data.log")
        return ["--config", str(self.overlay)]

    def peer_data(self) -> list[str]:
        return ["--dataset-root", str(self.dataset), "--repo-id", REPO_ID]

    def check_data(self) -> list[str]:
        return ["--repo-id", REPO_ID]

    def eval_commands(self, ckpt: Path, ev: Path) -> list[list[str]]:
        """Clean (``--episodes`` a task), then the robustness suite's seven axes at levels 1 and 3
        (``--robust-episodes`` a task and cell; its clean episodes are the first clean ones)."""
        base = [rr.WAMKIT, "eval", "--env", "libero", "--checkpoint", str(ckpt), "--tasks", *TASKS,
                "--first-episode", str(self.first), "--workers", "2", "--threads", "1", "--videos", "0", "--out", str(ev)]
        cmds = [[*base, "--episodes", str(self.episodes)]]
        if self.robust_episodes:
            cmds.append([*base, "--suite", "robustness", "--levels", "1", "3", "--episodes", str(self.robust_episodes)])
        return cmds

    def expert(self) -> None:
        if not self.unit_done("expert"):
            self.evaluate("expert", Path("expert"), {"policy": "LIBERO-Object scripted pick-and-place expert (oracle)"})

    def unit(self, name: str) -> None:
        if name == "expert":
            return self.expert()
        m = re.fullmatch(r"(fast-wam-no-video|fast-wam-augment|fast-wam|mt-wam-augment|mt-wam)(?:-x([1-9]\d*))?-s(\d+)", name)
        if m:
            return self.wam(m[1], int(m[3]), scale=int(m[2]) if m[2] else None)
        m = re.fullmatch(r"([a-z-]+?)(?:-x([1-9]\d*))?", name)
        scale = int(m[2]) if m and m[2] else None
        if m and m[1] == "act":
            return self.peer("act", "act", [], scale=scale)
        if m and m[1] in rr.DIFFUSION_VARIANTS:
            return self.peer(m[1], "diffusion", rr.DIFFUSION_VARIANTS[m[1]], scale=scale)
        raise SystemExit(f"libero_runs: unknown unit {name!r} (expert, fast-wam-s<k>, mt-wam-s<k>, "
                         f"fast-wam-no-video-s<k> (the no-world-model control), fast-wam-augment-s<k>, mt-wam-augment-s<k>, act, "
                         f"{', '.join(rr.DIFFUSION_VARIANTS)}; -x<k> before -s<k> or at the end: k x the budget)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, required=True, help="the scripted LIBERO-Object set (wamkit data libero)")
    ap.add_argument("--only", nargs="+", default=["expert", "fast-wam-s0", "mt-wam-s0", "act", "diffusion-sample"],
                    help="units to run, in order")
    ap.add_argument("--episodes", type=int, default=5, help="evaluation episodes per task")
    ap.add_argument("--first-episode", type=int, default=10, help="first held-out init state")
    ap.add_argument("--robust-episodes", type=int, default=1,
                    help="robustness-suite episodes per task and cell (levels 1, 3; 0: clean only)")
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "results-libero", help="checkpoints and logs")
    ap.add_argument("--results", type=Path, default=RESULTS, help="per-unit results (committed)")
    a = ap.parse_args(argv)
    rr.RESULTS = a.results.resolve()
    a.runs.mkdir(parents=True, exist_ok=True)
    pipe = LiberoPipeline(a.runs.resolve(), [0], a.dataset.expanduser().resolve(), a.episodes, a.first_episode,
                          a.robust_episodes)
    for name in a.only:
        pipe.unit(name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
