#!/usr/bin/env python
"""How much video co-training pays (issue 30): Fast-WAM with its video loss down-weighted, at equal
wall-clock, against Fast-WAM (video weight 1, the paper's λ_v) and the no-world-model control
(weight 0 in effect: ``fast-wam-no-video``, which skips the video pass and so gets more steps).

    .venv/bin/python benchmarks/cotrain_runs.py [--weights 0.1] [--seeds 0 1 2] [--only UNIT ...]

Why: at weight 1 the trunk's video loss is ~17× the action loss at the end of training
(``fast-wam-x1-s0``: 1.44 against 0.084), so the gradients that reach the shared video trunk are
mostly the video target's, and the control (actions only) is at least as good a policy. A smaller
weight keeps the future-video target but lets the actions shape the trunk more.

Units ``fast-wam-vw<w>-s<k>`` (``benchmarks/results_runs.py``'s protocol and folders): the
``fast-wam`` preset with ``model.targets.video.weight=<w>``, trained at **Fast-WAM's own budget**
(``fast-wam-x1-s<k>``'s 1 070 steps: the weight changes no cost, so equal steps are equal
wall-clock), on the same demo dataset with the same seeds and evaluation, so each is paired episode
for episode with ``fast-wam-x1-s<k>`` and ``fast-wam-no-video-s<k>``. Each also gets ``wamkit imagine``
on the held-out clips (``imagine.json``): what the lighter video target costs the world model.
Order: every weight at seed 0, then the other seeds one weight at a time.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_runs as rr  # noqa: E402


def variant(weight: float) -> str:
    return f"-vw{weight:g}"


class CotrainPipeline(rr.Pipeline):
    def __init__(self, runs: Path, seeds: list[int], weights: list[float], only: list[str] | None = None):
        super().__init__(runs, seeds, only)
        self.weights = weights

    def all(self) -> None:
        self.demo_data()
        order = [(w, self.seeds[0]) for w in self.weights] + [(w, s) for w in self.weights for s in self.seeds[1:]]
        for weight, seed in order:
            name = self.wam("fast-wam", seed, variant=variant(weight),
                            extra=["--set", f"model.targets.video.weight={weight:g}"])
            self.imagined(name)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", type=float, nargs="+", default=[0.1], help="video loss weights (λ_v) to run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--runs", type=Path, default=rr.ROOT / "runs" / "results", help="checkpoints and logs (not committed)")
    ap.add_argument("--results", type=Path, default=rr.RESULTS, help="per-unit results (committed)")
    ap.add_argument("--only", nargs="+", metavar="UNIT", help="run only these units, in the pipeline's order")
    a = ap.parse_args(argv)
    if any(not 0 < w for w in a.weights):
        ap.error(f"--weights: each must be > 0 (got {a.weights}); weight 0 is the control, fast-wam-no-video")
    rr.RESULTS = a.results.resolve()
    a.runs.mkdir(parents=True, exist_ok=True)
    CotrainPipeline(a.runs.resolve(), a.seeds, a.weights, a.only).all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
