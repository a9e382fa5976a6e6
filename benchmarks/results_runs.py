#!/usr/bin/env python
"""Every run behind docs/results.md at one training budget, one policy at a time, resumable across
sessions and machines.

    .venv/bin/python benchmarks/results_runs.py [--seeds 0 1 2] [--runs runs/results] [--only UNIT ...]

The work comes in **units**, each one policy: train it, check it, evaluate it, and copy what the
table needs (per-episode results, the training summary) into ``benchmarks/results/<name>/``, which
is committed. A unit whose results are there is skipped, so a later session (a fresh machine, no
checkpoints) goes on with the next unit, and ``benchmarks/results_table.py`` pools whatever units
exist. Order: ``expert`` (the oracle), ``mt-wam-s0``, ``fast-wam-s0``, ``act``, the Diffusion Policy
variants, the other seeds of both presets, ACT's other seeds, Diffusion Policy's other seeds, the
MT-WAM ablations (``ABLATIONS``) at seed 0, then each ablation's other seeds, one ablation at a
time (so a cut-off session leaves whole ablations at every seed, not every ablation part-done), then
the augmented presets (``AUGMENTED``), both at each seed in turn, their peer (Diffusion Policy with
lerobot's image augmentation, ``PEER_AUGMENTED``) at each seed, the no-world-model control
(``CONTROLS``: ``fast-wam-no-video``, actions only, at equal wall-clock from
``benchmarks/results/control_rates.json``) at each seed with its reference ``fast-wam-x1-s<seed>``,
then success against budget:
``BUDGET_POLICIES`` at 1×, 2× and then 4× their steps (units ``<policy>-x<k>-s<seed>``; a peer's seed 0
``<policy>-x<k>``), the first ``BUDGET_SEEDS`` seeds; the 1× units re-train the references on the
current code and demo dataset (the units before 2026-12-22 were trained on demo BUILD_VERSION 1).

* **budget**: ``mt-wam`` at 800 steps × 16 (``make demo``'s). **Fast-WAM** gets the same
  wall-clock time: its steps are 800 × (its sustained steps/s ÷ mt-wam's), the ratio measured by
  ``benchmarks/train_rates.py`` (both presets trained interleaved, A B B A, through ``wamkit
  train``) and committed as ``benchmarks/results/train_rates.json``. The **MT-WAM ablations** train
  mt-wam's 800 steps (equal updates: the part removed or changed is the only difference; what each
  part costs in time is the rate file's). The **peers** get mt-wam's wall-clock the same way
  (``benchmarks/results/peer_rates.json``: ``train_rates.py --presets mt-wam --peers ...``; lerobot's
  trainer, both cores); a policy no rate file names falls back to an 80-step probe of this session
  (``session.json``). Step counts, not seconds, are what a
  unit records, so units trained on different machines (this project's 2-core machines differ ~4×
  in speed) stay comparable. Units of the earlier design (every WAM budget from 80-step probes,
  which put Fast-WAM at 2× mt-wam's steps where its measured speed is ~1.3×, and ACT and Diffusion
  Policy at ~½ and ~¼ of their equal wall-clock steps) are kept under
  ``benchmarks/results/old-budget/``.
* **peers** through lerobot's trainer (``scripts/train_peers.py``) with both cores (the machine is
  theirs, as it is the WAMs'). Diffusion Policy runs in the recipes of ``DIFFUSION_VARIANTS``; each is
  checked open-loop on held-out episodes (rollout seed 1000) against the mean-action predictor, and
  only a variant that beats it is evaluated.
* **eval**: ``wamkit eval`` clean (5 tasks × 10 episodes) and robustness (7 axes × levels 1, 3 ×
  5 tasks × 3 episodes), 150 steps max, 2 workers × 1 thread, one episode at a time (``--batch 1``).
* **probes** need quiet cores: a probe run beside other work (or paused) under-measures its
  preset's speed and shortens its budget; pausing a unit's training or evaluation is harmless.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
WAMKIT = str(BIN / "wamkit")
RESULTS = ROOT / "benchmarks" / "results"  # --results
MT_STEPS = 800
IMAGINE_CLIPS = 24  # held-out clips of the five demo tasks for `wamkit imagine` (10 Euler steps, seed 0)
# in RESULTS: benchmarks/train_rates.py's interleaved measurements (WAM presets; lerobot peers)
RATE_FILES = ("train_rates.json", "peer_rates.json", "augment_rates.json", "control_rates.json")
# the augmented peer's speed beside its base recipe's (PEER_AUGMENTED): only their ratio is used
PEER_AUGMENT_RATES = "peer_augment_rates.json"
PEER_AUGMENT_COMMAND = ("benchmarks/train_rates.py --presets mt-wam --peers diffusion-sample diffusion-sample-augment "
                        "--out benchmarks/results/peer_augment_rates.json")
EVAL = ["--max-steps", "150", "--workers", "2", "--threads", "1", "--videos", "0"]
# MT-WAM ablations, after both presets' seeds: seed 0 of each, then each one's other seeds in turn. The depth sweep's
# M = 10 of 30 (fraction 1/3) is mt-wam itself.
ABLATIONS = ["mt-wam-no-features", "mt-wam-actions-read-features", "mt-wam-branch-m5", "mt-wam-branch-m20"]
# Both presets with training-time image augmentation (issue 30), at equal wall-clock like the presets
# themselves (augment_rates.json: latents are encoded every step), after the ablations, seed by seed.
AUGMENTED = ["mt-wam-augment", "fast-wam-augment"]
# The no-world-model control (issue 30: does the world model pay for itself?): Fast-WAM trained on actions
# alone, at equal wall-clock (control_rates.json), at every seed, each followed by its like-for-like
# reference (the budget sweep's <preset>-x1-s<seed>: same code and demo dataset), after the augmented units.
CONTROLS = {"fast-wam-no-video": "fast-wam"}
# Success against budget (issue 30): these policies at k × their unit's steps (same recipe, the schedule
# stretched), the first BUDGET_SEEDS seeds, after the augmented units, one scale at a time.
BUDGET_SCALES = [1, 2, 4]  # 1: the sweep's own reference, on today's code and demo dataset (BUILD_VERSION 2)
BUDGET_POLICIES = ["mt-wam", "fast-wam", "diffusion-sample"]
BUDGET_SEEDS = 2


def eval_args() -> list[str]:
    """EVAL, and one episode at a time where ``wamkit eval`` has lockstep (``--batch``, default 8):
    the units before it ran one at a time, and paired comparisons want the same arithmetic."""
    helptext = subprocess.run([WAMKIT, "eval", "--help"], capture_output=True, text=True).stdout
    return EVAL + (["--batch", "1"] if "--batch" in helptext else [])
# Diffusion Policy for a minutes-long CPU budget (the base recipe: scripts/train_peers.py): one
# observation frame halves the ResNet work (twice the steps fit), a higher lr for the short schedule,
# x0 ("sample") or ε prediction.
DIFFUSION_VARIANTS: dict[str, list[str]] = {
    "diffusion-sample": ["--policy.n_obs_steps=1", "--policy.drop_n_last_frames=8", "--policy.prediction_type=sample",
                         "--policy.optimizer_lr=5e-4"],
    "diffusion-eps": ["--policy.n_obs_steps=1", "--policy.drop_n_last_frames=8", "--policy.prediction_type=epsilon",
                      "--policy.optimizer_lr=5e-4"],
}
# The augmented presets' peer: Diffusion Policy with lerobot's own image augmentation on top of its random
# crop (``ImageTransforms`` at lerobot's defaults: per frame up to 3 of brightness, contrast, saturation,
# hue, sharpness and a small affine), at its own equal wall-clock: its base recipe's steps × the speed ratio
# of the two, measured side by side (peer_augment_rates.json), so a drift of the peers' speed against
# mt-wam's between sessions leaves the pair's budgets consistent.
PEER_AUGMENTED: dict[str, list[str]] = {
    "diffusion-sample-augment": [*DIFFUSION_VARIANTS["diffusion-sample"], "--dataset.image_transforms.enable=true"]}
PEER_RECIPES = {**DIFFUSION_VARIANTS, **PEER_AUGMENTED}


def scaled(scale: int | None) -> str:
    """A unit name's budget part: none for the units at their budget (None), ``-x<scale>`` for the
    budget sweep's (``-x1`` included: re-trained references)."""
    return "" if scale is None else f"-x{scale}"


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(cmd: list[str], logfile: Path) -> float:
    logfile.parent.mkdir(parents=True, exist_ok=True)
    log(" ".join(cmd))
    t0 = time.perf_counter()
    with open(logfile, "a") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True, cwd=ROOT)
    return time.perf_counter() - t0


def logged_steps_per_s(logfile: Path, after: int = 0) -> float:
    """Mean of the trainer's logged ``steps/s`` windows that end after step ``after`` (the first
    window, with start-up, is always left out)."""
    found = re.findall(r"step (\d+)/\d+ \|.*?\| ([0-9.]+) steps/s \|", logfile.read_text())
    rates = [float(r) for k, r in found[1:] if int(k) > after] or [float(r) for _, r in found[-1:]]
    return sum(rates) / len(rates)


def final_losses(run_dir: Path, last: int = 50) -> dict[str, float]:
    """Each ``loss…`` term of a run's ``metrics.jsonl``, averaged over its last ``last`` rows."""
    tail = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()][-last:]
    return {k: round(sum(r[k] for r in tail) / len(tail), 4) for k in tail[-1] if k.startswith("loss")}


def wait_for_training(name: str, run_dir: Path | None = None) -> None:
    """Wait while a ``wamkit train`` of run ``name`` (or a ``--resume`` of ``run_dir``) started by an
    earlier pipeline still runs."""
    patterns = [f"wamkit train .*train.name={name} "] + ([f"wamkit train --resume {run_dir}$"] if run_dir else [])
    while any(subprocess.run(["pgrep", "-f", p], capture_output=True).returncode == 0 for p in patterns):
        time.sleep(20)


class Pipeline:
    def __init__(self, runs: Path, seeds: list[int], only: list[str] | None = None):
        self.runs, self.seeds = runs, seeds
        self.only = set(only) if only else None  # unit names to run (the rest are skipped); None: all
        self.logs = runs / "logs"
        self.session = runs / "session.json"  # probes of this machine (not committed)
        self.probes = json.loads(self.session.read_text()) if self.session.exists() else {}
        from wamkit.runtime.data.demo import default_demo_root
        from wamkit.runtime.imagine import HELDOUT_EPISODES, HELDOUT_SEED

        self.heldout = str(default_demo_root(seed=HELDOUT_SEED, episodes=HELDOUT_EPISODES))

    def _save_probes(self) -> None:
        self.session.write_text(json.dumps(self.probes, indent=2) + "\n")

    # ------------------------------------------------------------------ probes (this machine)
    def wam_rate(self, preset: str) -> float:
        """Steady steps/s of ``preset`` on this machine (a 60-step run, teacher cache warm)."""
        if preset == "mt-wam" and preset not in self.probes and (self.logs / "mt-wam-s0.log").is_file():
            # the default run of this session, past its first epoch (the teachers fill their cache)
            self.probes[preset] = logged_steps_per_s(self.logs / "mt-wam-s0.log", after=300)
            self._save_probes()
        if preset not in self.probes:
            logf = self.logs / f"probe-{preset}.log"
            shutil.rmtree(self.runs / "probe" / preset, ignore_errors=True)
            run([WAMKIT, "train", "--preset", preset, "--set", f"train.run_dir={self.runs / 'probe'}", "--set",
                 f"train.name={preset}", "--set", "train.log_every=20", "--set", "train.steps=80"], logf)
            self.probes[preset] = logged_steps_per_s(logf)
            self._save_probes()
        return self.probes[preset]

    def budget(self, name: str, probed) -> int:
        """Steps of policy ``name``: mt-wam's for mt-wam and its ablations; else the equal wall-clock
        steps of the rate files, or ``probed()`` (this session's probes) for a policy they lack."""
        if name == "mt-wam" or name in ABLATIONS:
            return MT_STEPS
        if name in PEER_AUGMENTED:  # its base recipe's steps × their speed ratio, measured side by side
            base = name.removesuffix("-augment")
            try:
                table = json.loads((RESULTS / PEER_AUGMENT_RATES).read_text())["presets"]
                ratio = table[name]["median"] / table[base]["median"]
            except (OSError, ValueError, KeyError) as exc:
                raise SystemExit(f"results_runs: {RESULTS / PEER_AUGMENT_RATES} gives no rates of {name} and {base} "
                                 f"({type(exc).__name__}: {exc}); measure them on quiet cores: "
                                 f".venv/bin/python {PEER_AUGMENT_COMMAND}") from None
            base_steps = self.budget(base, lambda: self.steps_for(self.peer_seconds_per_step(base, "diffusion",
                                                                                             PEER_RECIPES[base])))
            return int(round(base_steps * ratio, -1))
        for f in RATE_FILES:
            table = json.loads((RESULTS / f).read_text())["presets"] if (RESULTS / f).is_file() else {}
            if name in table:
                return int(table[name]["equal_wall_steps"])
        return probed()

    def check_budget(self, name: str, steps: int) -> None:
        recorded = json.loads((RESULTS / name / "train.json").read_text()).get("steps")
        if recorded != steps:
            raise SystemExit(f"results_runs: {RESULTS / name} was trained {recorded} steps, the budget is now "
                             f"{steps}: move it under {RESULTS / 'old-budget'} (or restore the rate files)")

    def peer_seconds_per_step(self, name: str, policy: str, extra: list[str]) -> float:
        key = f"peer:{name}"
        if key not in self.probes:
            pdir = self.runs / "probe" / name
            shutil.rmtree(pdir, ignore_errors=True)
            run(self.train_peers + ["--policy", policy, *self.peer_data(), "--output-dir", str(pdir), "--steps", "50",
                                    "--save-freq", "0", "--log-freq", "10", "--threads", "0", "--quiet", "--", *extra],
                self.logs / f"probe-{name}.log")
            curve = json.loads((pdir / "peer_summary.json").read_text())["loss_curve"][1:]
            self.probes[key] = sum(e["updt_s"] + e.get("data_s", 0.0) for e in curve) / len(curve)
            self._save_probes()
        return self.probes[key]

    def steps_for(self, seconds_per_step: float) -> int:
        """Steps that take as long as mt-wam's 800 on this machine."""
        return int(round(MT_STEPS / self.wam_rate("mt-wam") / seconds_per_step, -1))

    @property
    def train_peers(self) -> list[str]:
        return [str(BIN / "python"), str(ROOT / "scripts" / "train_peers.py")]

    # ------------------------------------------------------------------ what a benchmark changes
    def train_data(self) -> list[str]:
        """``wamkit train`` arguments that pick the data (the demo dataset: none)."""
        return []

    def peer_data(self) -> list[str]:
        """``train_peers.py`` arguments that pick the data (the demo dataset: none)."""
        return []

    def check_data(self) -> list[str]:
        """``train_peers.py check`` arguments beside ``--dataset-root`` (the demo's repo id: none)."""
        return []

    def eval_commands(self, ckpt: Path, ev: Path) -> list[list[str]]:
        """The ``wamkit eval`` commands of a unit: clean (5 tasks × 10) and robustness (levels 1, 3 × 3)."""
        args = eval_args()
        return [[WAMKIT, "eval", "--checkpoint", str(ckpt), "--episodes", "10", *args, "--out", str(ev)],
                [WAMKIT, "eval", "--checkpoint", str(ckpt), "--suite", "robustness", "--levels", "1", "3", "--episodes",
                 "3", *args, "--out", str(ev)]]

    # ------------------------------------------------------------------ units
    def unit_done(self, name: str) -> bool:
        """Whether unit ``name`` has its results (or a refusal), or is left out by ``--only``."""
        if self.only is not None and name not in self.only:
            return True
        return (RESULTS / name / "episodes.jsonl").is_file() or (RESULTS / name / "refused.json").is_file()

    def wam(self, preset: str, seed: int, scale: int | None = None, *, variant: str = "",
            extra: Sequence[str] = ()) -> str:
        """Unit ``<preset><variant>-s<seed>`` (``…-x<scale>-s<seed>`` in the budget sweep, ``scale`` ×
        the budget): ``preset`` at its budget, trained with ``extra`` ``wamkit train`` arguments
        (recorded) where a ``variant`` changes something but the budget (a start, a codec, an lr).
        Returns the unit's name."""
        name = f"{preset}{variant}{scaled(scale)}-s{seed}"
        steps = (scale or 1) * self.budget(preset, lambda: int(round(MT_STEPS * self.wam_rate(preset) / self.wam_rate("mt-wam"), -1)))
        if self.unit_done(name):
            if (RESULTS / name / "train.json").is_file():
                self.check_budget(name, steps)
            return name
        run_dir = self.runs / name
        logf = self.logs / f"{name}.log"
        wall = None
        wait_for_training(name, run_dir)
        if not (run_dir / "checkpoints" / f"{steps:07d}").exists():
            shutil.rmtree(self.runs / "eval" / name, ignore_errors=True)  # another checkpoint's episodes
            resumed = False
            if self.resumable(run_dir, steps):  # a session cut off mid-training: go on from its last checkpoint
                try:
                    run([WAMKIT, "train", "--resume", str(run_dir)], logf)
                    resumed = True
                except subprocess.CalledProcessError:
                    log(f"{name}: the resume failed (see {logf}); training it again from the start")
            if not resumed:
                shutil.rmtree(run_dir, ignore_errors=True)
                wall = run([WAMKIT, "train", "--preset", preset, *self.train_data(), *extra, "--set", f"train.run_dir={self.runs}",
                            "--set", f"train.name={name}", "--set", f"train.seed={seed}", "--set", f"train.steps={steps}"], logf)
        summary = {"preset": preset, "seed": seed, "steps": steps, "budget_scale": scale or 1, "batch_size": 16, "wall_s": wall,
                   **({"extra_flags": list(extra)} if extra else {}),
                   "steps_per_s": round(logged_steps_per_s(logf), 3), "final_losses_mean_last_50": final_losses(run_dir)}
        self.evaluate(name, run_dir, summary)
        return name

    def imagine(self, run_dir: Path) -> dict:
        """``wamkit imagine`` of ``run_dir`` on the held-out demo clips: its summary (mean sampled and
        one-step MSE, copy's, the codec's floor), cached in ``run_dir/imagine-heldout``."""
        out = run_dir / "imagine-heldout"
        if not (out / "imagine.json").is_file():
            run([WAMKIT, "imagine", "--checkpoint", str(run_dir), "--clips", str(IMAGINE_CLIPS), "--data",
                 self.heldout, "--out", str(out)], self.logs / f"imagine-{run_dir.name}.log")
        s = json.loads((out / "imagine.json").read_text())
        return {k: v for k, v in s.items() if not isinstance(v, list)}

    def imagined(self, name: str) -> None:
        """Unit ``name``'s world model on held-out clips into ``benchmarks/results/<name>/imagine.json``,
        once its episodes are in and while its checkpoint is on this machine."""
        if (RESULTS / name / "episodes.jsonl").is_file() and not (RESULTS / name / "imagine.json").is_file() \
                and (self.runs / name / "last").is_file():
            (RESULTS / name / "imagine.json").write_text(json.dumps(self.imagine(self.runs / name), indent=2) + "\n")

    @staticmethod
    def resumable(run_dir: Path, steps: int) -> bool:
        """Whether ``run_dir`` holds a checkpoint of a run planned for ``steps`` steps (the resumed run
        computes what the uninterrupted one would: resume is bit-exact; its wall time is not recorded)."""
        import yaml

        try:
            cfg = yaml.safe_load((run_dir / "config.yaml").read_text())["config"]
            return (run_dir / "last").is_file() and int(cfg["train"]["steps"]) == steps
        except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError):
            return False

    def peer(self, base: str, policy: str, extra: list[str], seed: int = 0, scale: int | None = None) -> None:
        """Peer unit ``base`` (seed 0, lerobot seed 1000: the first unit's name) or ``base-s<seed>``
        (``base-x<scale>``… at ``scale`` × the budget)."""
        name = base + scaled(scale) + ("" if seed == 0 else f"-s{seed}")
        steps = (scale or 1) * self.budget(base, lambda: self.steps_for(self.peer_seconds_per_step(base, policy, extra)))
        if self.unit_done(name):
            if (RESULTS / name / "train.json").is_file():
                self.check_budget(name, steps)
            return
        pdir = self.runs / "peers" / name
        if not (pdir / "peer_summary.json").exists():
            shutil.rmtree(pdir, ignore_errors=True)
            shutil.rmtree(self.runs / "eval" / name, ignore_errors=True)  # another checkpoint's episodes
            run(self.train_peers + ["--policy", policy, *self.peer_data(), "--output-dir", str(pdir), "--steps", str(steps), "--seed",
                                    str(1000 + seed), "--threads", "0", "--quiet", "--", *extra], self.logs / f"{name}.log")
        ps = json.loads((pdir / "peer_summary.json").read_text())
        out = subprocess.run(self.train_peers + ["check", str(pdir), "--dataset-root", self.heldout, *self.check_data(),
                                                 "--threads", "2"],
                             capture_output=True, text=True, check=True, cwd=ROOT).stdout
        check = json.loads(out[out.index("{"):])
        summary = {"policy": policy, "extra_flags": extra, "seed": 1000 + seed, "steps": steps, "budget_scale": scale or 1,
                   "batch_size": ps["batch_size"],
                   "wall_s": ps["wall_s"], "learnable_params": ps["learnable_params"], "final_loss": ps["final_loss"],
                   "heldout_open_loop": {k: check[k] for k in ("mae", "mae_mean_action", "mae_zero_action", "frames")}}
        if check["mae"] >= check["mae_mean_action"]:
            (RESULTS / name).mkdir(parents=True, exist_ok=True)
            (RESULTS / name / "refused.json").write_text(json.dumps(
                {**summary, "why": "held-out open-loop MAE not below the mean-action predictor's"}, indent=2) + "\n")
            log(f"{name}: refused (MAE {check['mae']} >= mean action {check['mae_mean_action']})")
            return
        self.evaluate(name, pdir, summary)

    def evaluate(self, name: str, ckpt: Path, summary: dict) -> None:
        ev = self.runs / "eval" / name
        logf = self.logs / f"eval-{name}.log"
        t0 = time.perf_counter()
        for cmd in self.eval_commands(ckpt, ev):
            run(cmd, logf)
        dst = RESULTS / name
        dst.mkdir(parents=True, exist_ok=True)
        from wamkit.runtime.eval.summary import load_episodes

        rows = load_episodes(ev)  # every episode, whatever the task names (LIBERO's hold a slash)
        tmp = dst / "episodes.jsonl.tmp"
        tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in rows))
        (dst / "train.json").write_text(json.dumps({**summary, "eval_s": round(time.perf_counter() - t0, 1),
                                                    "date": time.strftime("%Y-%m-%d")}, indent=2) + "\n")
        tmp.replace(dst / "episodes.jsonl")  # last: its presence marks the unit done
        log(f"{name}: {sum(r['success'] for r in rows)}/{len(rows)} episodes succeeded")

    def expert(self) -> None:
        """The scripted expert (the simulator's state, no learning): shows what the perturbations leave solvable."""
        if not self.unit_done("expert"):
            self.evaluate("expert", Path("expert"), {"policy": "Meta-World scripted expert (oracle)"})

    def demo_data(self) -> None:
        """The demo dataset the units train on and the held-out set ``self.heldout`` (built once)."""
        from wamkit.runtime.imagine import HELDOUT_EPISODES, HELDOUT_SEED

        run([WAMKIT, "data", "demo"], self.logs / "data.log")
        run([WAMKIT, "data", "demo", "--seed", str(HELDOUT_SEED), "--episodes", str(HELDOUT_EPISODES)],
            self.logs / "data.log")

    def all(self) -> None:
        self.demo_data()
        self.expert()
        first, rest = self.seeds[0], self.seeds[1:]
        self.wam("mt-wam", first)
        self.wam("fast-wam", first)
        self.peer("act", "act", [])
        for name, extra in DIFFUSION_VARIANTS.items():
            self.peer(name, "diffusion", extra)
            if (RESULTS / name / "episodes.jsonl").is_file():
                break  # the first variant that beats the mean action stands for Diffusion Policy
        for s in rest:
            self.wam("mt-wam", s)
            self.wam("fast-wam", s)
        for s in rest:  # ACT's spread across training seeds: the WAMs-vs-ACT question turns on it
            self.peer("act", "act", [], seed=s)
        dp = next((n for n in DIFFUSION_VARIANTS if (RESULTS / n / "episodes.jsonl").is_file()), None)
        for s in rest:  # the strongest peer's spread, before the ablations: the headline turns on it too
            if dp:
                self.peer(dp, "diffusion", DIFFUSION_VARIANTS[dp], seed=s)
        for preset in ABLATIONS:
            self.wam(preset, first)
        for preset in ABLATIONS:
            for s in rest:
                self.wam(preset, s)
        for s in self.seeds:
            for preset in AUGMENTED:
                self.wam(preset, s)
        for s in self.seeds:  # the augmented presets' peer, same seeds
            self.peer("diffusion-sample-augment", "diffusion", PEER_AUGMENTED["diffusion-sample-augment"], seed=s)
        for s in self.seeds:
            for preset, reference in CONTROLS.items():
                self.wam(preset, s)
                self.wam(reference, s, scale=1)
        for scale in BUDGET_SCALES:
            for s in self.seeds[:BUDGET_SEEDS]:
                for p in BUDGET_POLICIES:
                    if p in PEER_RECIPES:
                        self.peer(p, "diffusion", PEER_RECIPES[p], seed=s, scale=scale)
                    else:
                        self.wam(p, s, scale=scale)


def main(argv: list[str] | None = None) -> int:
    global RESULTS
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--runs", type=Path, default=ROOT / "runs" / "results", help="checkpoints and logs (not committed)")
    ap.add_argument("--results", type=Path, default=RESULTS, help="per-unit results (committed)")
    ap.add_argument("--only", nargs="+", metavar="UNIT", help="run only these units (names as in benchmarks/results/), "
                    "in the pipeline's order; the demo datasets are built first as always")
    a = ap.parse_args(argv)
    RESULTS = a.results.resolve()
    a.runs.mkdir(parents=True, exist_ok=True)
    Pipeline(a.runs.resolve(), a.seeds, a.only).all()
    return 0


if __name__ == "__main__":
    sys.exit(main())
