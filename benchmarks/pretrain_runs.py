#!/usr/bin/env python
"""Video pretraining at equal action steps (issue 30 item 2): does a world model pretrained once on
action-free video of all 50 Meta-World tasks make Fast-WAM a better policy on the five demo tasks?

    .venv/bin/python benchmarks/pretrain_runs.py [--seeds 0 1 2] [--only UNIT ...]

Units, in order (``benchmarks/results_runs.py``'s protocol and folders: ``runs/results``,
``benchmarks/results/<unit>``):

* ``video-pretrain-t50``: the ``video-pretrain`` preset (the video expert alone, no action loss) on
  the **corpus**: the scripted experts of all 50 Meta-World v3 tasks, ``CORPUS_EPISODES`` episodes
  each, rollout seed 0 (``wamkit data demo --tasks <50> --episodes 10``; the evaluation's episode
  seeds come from another stream, ``wamkit.runtime.eval.spec.episode_seed``, so none is in it),
  ``PRETRAIN_STEPS`` steps, its own conv VAE fitted on the corpus. Not evaluated (it has no
  actions); its cost (steps, wall, frames) is recorded, which every downstream task shares.
* ``fast-wam-pt50-s<k>``: Fast-WAM started from it (``model.init_from``: the video expert and the
  proprio encoder; the action expert re-derived from the loaded backbone, the codec reused) and
  trained at **Fast-WAM's own budget** (``fast-wam-x1-s<k>``'s 1 070 action steps), so it is paired
  episode for episode with ``fast-wam-x1-s<k>`` (same demo dataset, seeds and evaluation).
* The why, at seed 0 — each changes one thing against ``fast-wam-pt50-s0`` or ``fast-wam-x1-s0``:
  ``fast-wam-codec50-s0`` (from scratch, with the pretrained run's codec: the codec alone), then
  the other seeds of ``fast-wam-pt50``, then ``fast-wam-pt50-lr1e-4-s0`` (the fine-tune at 1e-4,
  the paper's lr for pretrained weights) and ``fast-wam-pt50-rand-s0`` (the action expert random
  instead of derived from the pretrained backbone).

Every Fast-WAM unit also gets ``wamkit imagine`` (24 held-out clips of the five demo tasks, 10 Euler
steps, seed 0) into ``benchmarks/results/<unit>/imagine.json``, beside its episodes.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import results_runs as rr  # noqa: E402

PRETRAIN = "video-pretrain-t50"
PRETRAIN_STEPS = 3200
CORPUS_EPISODES = 10


def corpus_tasks() -> list[str]:
    import metaworld

    return sorted(metaworld.ML1.ENV_NAMES)


class PretrainPipeline(rr.Pipeline):
    @property
    def pretrained(self) -> Path:
        return self.runs / PRETRAIN

    def corpus_overlay(self) -> Path:
        import yaml

        path = self.runs / "corpus-t50.yaml"
        path.write_text(yaml.safe_dump({"data": {"demo": {"tasks": corpus_tasks(), "episodes": CORPUS_EPISODES}}}))
        return path

    def pretrain(self, needed: bool) -> None:
        """The pretraining run, resumable, where its summary
        (``benchmarks/results/video-pretrain-t50/train.json``) is missing or a unit still ``needed``
        its checkpoint (a fresh machine trains it again: the steps are recorded, not the weights)."""
        dst = rr.RESULTS / PRETRAIN / "train.json"
        if dst.is_file() and (not needed or (self.pretrained / "last").is_file()):
            return
        logf = self.logs / f"{PRETRAIN}.log"
        rr.wait_for_training(PRETRAIN, self.pretrained)
        wall = None
        if not (self.pretrained / "checkpoints" / f"{PRETRAIN_STEPS:07d}").exists():
            if self.resumable(self.pretrained, PRETRAIN_STEPS):
                rr.run([rr.WAMKIT, "train", "--resume", str(self.pretrained)], logf)
            else:
                shutil.rmtree(self.pretrained, ignore_errors=True)
                wall = rr.run([rr.WAMKIT, "train", "--preset", "video-pretrain", "--config", str(self.corpus_overlay()),
                               "--set", f"train.run_dir={self.runs}", "--set", f"train.name={PRETRAIN}",
                               "--set", f"train.steps={PRETRAIN_STEPS}"], logf)
        if dst.is_file():  # trained again for the units that need it; the summary stands
            return
        from wamkit.runtime.data.demo import default_demo_root, read_marker

        marker = read_marker(default_demo_root(tasks=corpus_tasks(), episodes=CORPUS_EPISODES)) or {}
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_text(json.dumps({
            "preset": "video-pretrain", "steps": PRETRAIN_STEPS, "batch_size": 16, "wall_s": wall,
            "steps_per_s": round(rr.logged_steps_per_s(logf), 3),
            "corpus": {"tasks": len(corpus_tasks()), "episodes_per_task": CORPUS_EPISODES,
                       "episodes": marker.get("episodes"), "frames": marker.get("frames"),
                       "build_s": marker.get("build_seconds")},
            "final_losses_mean_last_50": rr.final_losses(self.pretrained),
            "imagine": self.imagine(self.pretrained), "date": time.strftime("%Y-%m-%d")}, indent=2) + "\n")

    def fast_wam(self, seed: int, variant: str, extra: list[str]) -> None:
        self.imagined(self.wam("fast-wam", seed, variant=variant, extra=extra))

    def all(self) -> None:
        self.demo_data()
        rr.run([rr.WAMKIT, "data", "demo", "--tasks", *corpus_tasks(), "--episodes", str(CORPUS_EPISODES)],
               self.logs / "data.log")
        init = ["--set", f"model.init_from={self.pretrained}"]
        first, rest = self.seeds[0], self.seeds[1:]
        units = [(first, "-pt50", init),
                 (first, "-codec50", ["--set", f"model.latent_codec.weights={self.pretrained / 'codec.safetensors'}"]),
                 *((s, "-pt50", init) for s in rest),
                 (first, "-pt50-lr1e-4", [*init, "--set", "train.lr=1e-4"]),
                 (first, "-pt50-rand", [*init, "--set", "model.action_expert.init=random"])]
        self.pretrain(needed=not all(self.unit_done(f"fast-wam{v}-s{s}") for s, v, _ in units))
        for seed, variant, extra in units:
            self.fast_wam(seed, variant, extra)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--runs", type=Path, default=rr.ROOT / "runs" / "results", help="checkpoints and logs (not committed)")
    ap.add_argument("--results", type=Path, default=rr.RESULTS, help="per-unit results (committed)")
    ap.add_argument("--only", nargs="+", metavar="UNIT", help="run only these units, in the pipeline's order")
    a = ap.parse_args(argv)
    rr.RESULTS = a.results.resolve()
    a.runs.mkdir(parents=True, exist_ok=True)
    PretrainPipeline(a.runs.resolve(), a.seeds, a.only).all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
