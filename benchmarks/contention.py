"""Every phase under CPU contention: the CPU default's codec fit, teacher pass, training step and
evaluation tick, alone and beside one and three other torch jobs, with wamkit's thread policy and
with torch's defaults, side by side in one run.

    .venv/bin/python benchmarks/contention.py [--phases fit teachers train eval] [--others 0 1 3] [--seconds 20]
        [--beside hog|self]

Each measurement is a fresh process (OpenMP reads its settings when libgomp loads) that runs one
phase's real loop for ``--seconds`` after a warm-up and reports the median time per unit:

* ``fit``: a ``conv-vae`` fit step (the CPU default's codec: batch 32 of 32×32 crops, AdamW) on
  windows of the demo dataset (``make demo`` builds it; random frames of its shape otherwise);
* ``teachers``: mt-wam's two offline teachers (LK tracks on an 8×8 grid, EfficientNet-Lite0
  features) on a batch of 16 clips × 2 cameras, as the first training epoch runs them;
* ``train``: the CPU-default ``mt-wam`` training step (model only, batch 8, AdamW);
* ``eval``: one lockstep tick of 8 episodes: a batch-8 cached re-plan of ``fast-wam`` (16 actions,
  10 denoising steps) and the 8 Meta-World steps of each episode that follow it (lazy
  observations: the cameras render for the re-plan only).

The policy variant is what the ``wamkit`` command does: the spin bound before torch loads, threads
from the available cores, and the adaptive governor stepped by the phase's loop
(:class:`wamkit.runtime.progress.PhaseProgress`; training: the trainer's own call) — except for
``eval``, whose workers keep a fixed share of the cores (cores / 2 workers) so that an episode's
actions do not depend on the machine's load. The other jobs
are plain ``python -c`` loops of 384² matmuls with torch's default threads and spin, started before
the measured process (``--beside self``: copies of the measured phase and variant instead, so that
governed processes meet each other's governor). Reported: ms per unit, × its own alone time, and beside three against the
proportional share: four jobs that each want every core get a quarter of the machine each, so
4× the alone time is fair; the goal is ≤ 3× beside one and ≤ 1.5 × that share beside three.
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
VARIANTS = ("torch default", "wamkit policy")
EXTRA_VARIANTS = ("policy, 1 thread fixed", "policy, 2 threads fixed")  # --variants: what the governor chooses between
PHASES = ("fit", "teachers", "train", "eval")
ROOT = Path(__file__).resolve().parents[1]


class _Timer:
    """Progress sink that records the time of each update (and paces, when given a governor)."""

    def __init__(self, inner=None) -> None:
        self.inner, self.times, self.t = inner, [], time.perf_counter()

    def update(self, n: int = 1, **info) -> None:
        now = time.perf_counter()
        self.times.append((now - self.t) / n)
        self.t = now
        if self.inner is not None:
            self.inner.update(n, **info)

    def close(self) -> None:
        if self.inner is not None:
            self.inner.close()


def _loop(unit, seconds: float, progress) -> None:
    """Run ``unit()`` for 2 warm-up calls, then for ``seconds`` (at least 4 calls)."""
    for _ in range(2):
        unit()
    progress.t = time.perf_counter()
    t0, n = time.perf_counter(), 0
    while n < 4 or time.perf_counter() - t0 < seconds:
        unit()
        progress.update(1)
        n += 1


def _fit(progress, seconds: float) -> None:
    import torch

    from wamkit.components.codecs.conv_vae import ConvVAE, fit_conv_vae
    from wamkit.core.config.presets import resolve

    cfg = resolve("mt-wam").model.latent_codec
    try:
        from wamkit.runtime.codec_cache import collect_windows
        from wamkit.runtime.train.pipeline import open_dataset

        full = resolve("mt-wam")
        ds, _ = open_dataset(full, log=lambda m: None)
        video, _ = collect_windows(ds, cfg.fit.model_copy(update={"windows": 64}))
    except Exception:  # no demo dataset here: frames of its shape
        video = torch.rand(64, 3, 17, 64, 128) * 2 - 1
    assert isinstance(cfg, ConvVAE.Config)
    steps = 10_000  # the loop is stopped by time: a huge schedule, only its first steps run
    t0 = time.perf_counter()

    class Stop(Exception):
        pass

    class Timed(_Timer):
        def update(self, n=1, **info):
            super().update(n, **info)
            if len(self.times) > 2 and time.perf_counter() - t0 > seconds + 5:
                raise Stop

    timer = Timed(progress.inner)
    try:
        fit_conv_vae(cfg.model_copy(update={"fit": cfg.fit.model_copy(update={"steps": steps})}), video,
                     log=lambda m: None, progress=timer)
    except Stop:
        pass
    progress.times = timer.times[2:]


def _teachers(progress, seconds: float) -> None:
    import torch

    from wamkit.core.config.presets import resolve
    from wamkit.core.interfaces import BuildContext
    from wamkit.core.plan import follow_geometry
    from wamkit.core.plan import plan as make_plan
    from wamkit.core.registry import registry

    cfg = resolve("mt-wam")
    plan = make_plan(cfg)
    cfg = follow_geometry(cfg, plan.geometry)
    ctx = BuildContext(dims=cfg.model.dims, geometry=plan.geometry)
    teachers = [registry().get("teacher", t.type).build(t, ctx).freeze() for t in cfg.model.teachers.values()]
    g = torch.Generator().manual_seed(0)
    frames = (torch.rand(32, 3, 3, 64, 64, generator=g) * 255).round() / 255  # 16 clips x 2 cameras, 1 + P frames

    def unit():
        with torch.no_grad():
            for t in teachers:
                t.extract(frames)

    _loop(unit, seconds, progress)


def _train(progress, seconds: float) -> None:
    import torch

    from wamkit.testing.models import model_batch as tiny_batch

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.wam import WorldActionModel

    torch.manual_seed(0)
    model = WorldActionModel(resolve("mt-wam", sets=["model.backbone.init=random", "model.action_expert.init=random"]))
    batch = tiny_batch(model, 8)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def unit():
        loss, _ = model.losses(batch)
        loss.backward()
        opt.step()
        opt.zero_grad()

    _loop(unit, seconds, progress)


def _eval(progress, seconds: float) -> None:
    import numpy as np
    import torch

    from wamkit.core.config.presets import resolve
    from wamkit.runtime.eval.envs import MetaWorldEnv
    from wamkit.runtime.wam import WorldActionModel

    torch.manual_seed(0)
    model = WorldActionModel(resolve("fast-wam", sets=["model.backbone.init=random",
                                                       "model.action_expert.init=random"])).eval()
    g = model.asm.geometry
    d = model.config.model.dims
    envs = [MetaWorldEnv("push-v3") for _ in range(8)]
    obs = [e.reset(i) for i, e in enumerate(envs)]
    ref = torch.randn(8, g.latent_channels, g.ref_frames, g.grid[0] * 2, g.grid[1] * 2)  # patch 2 (tiny_batch)
    text, proprio = torch.randn(8, 5, d.text_dim), torch.randn(8, g.proprio_dim)
    rng = np.random.default_rng(0)

    def unit():
        for o in obs:  # what the policy reads at a re-plan
            o["observation.images.corner"], o["observation.images.gripper"]
        with torch.no_grad():
            model.sample_actions(ref, text, proprio, steps=10)
        for i, e in enumerate(envs):
            for _ in range(8):
                obs[i], _, done = e.step(rng.uniform(-1, 1, 4))
            if done:
                obs[i] = e.reset(i)

    try:
        _loop(unit, seconds, progress)
    finally:
        for e in envs:
            e.close()


def child(phase: str, policy: bool, seconds: float, fixed: int = 0) -> None:
    if policy:
        from wamkit.runtime.threads import bound_spinning

        bound_spinning()  # what the wamkit command does before torch loads
    import torch

    from wamkit.runtime import threads

    inner = None
    if policy:
        if phase == "eval" and not fixed:  # what each of `wamkit eval`'s default 2 workers gets: fixed
            fixed = max(1, threads.available_cores() // 2)  # threads keep episodes bit-identical
        info, gov, _ = threads.apply_policy(fixed)  # 0: threads from the cores, adaptive
        from wamkit.runtime.progress import PhaseProgress

        inner = PhaseProgress(phase, 0, show=False)
    else:
        info = {"threads": torch.get_num_threads(), "gomp_spincount": os.environ.get("GOMP_SPINCOUNT")}
    timer = _Timer(inner)
    {"fit": _fit, "teachers": _teachers, "train": _train, "eval": _eval}[phase](timer, seconds)
    gov = threads.governor()
    out = {"unit_s": statistics.median(timer.times), "units": len(timer.times), "threads_start": info["threads"],
           "threads_end": torch.get_num_threads(), "changes": gov.changes if gov else 0}
    print(json.dumps(out))


def child_args(phase: str, variant: str, seconds: float) -> list[str]:
    args = [sys.executable, __file__, "--child", phase, "--seconds", str(seconds)]
    if variant != "torch default":
        args.append("--policy")
    if variant.startswith("policy, "):
        args += ["--threads", variant.split()[1]]
    return args


def measure(phase: str, variant: str, others: int, seconds: float, beside: str = "hog") -> dict:
    """``beside``: ``hog`` (torch-default matmul loops) or ``self`` (copies of the measured phase and
    variant, e.g. two governed trainings side by side: each one's governor sees the other)."""
    env = {**CLEAN, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "HF_HUB_OFFLINE": "1"}
    hogs = [subprocess.Popen([sys.executable, "-c", HOG], env=CLEAN) if beside == "hog" else
            subprocess.Popen(child_args(phase, variant, 3 * seconds + 120), env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL) for _ in range(others)]
    try:
        time.sleep(0 if not others else 1.0 if beside == "hog" else 15.0)  # copies: past their start-up
        out = subprocess.run(child_args(phase, variant, seconds), env=env, capture_output=True, text=True, timeout=1800)
        if out.returncode != 0:
            raise RuntimeError(f"{phase} / {variant} beside {others}: {out.stderr[-2000:]}")
        return json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        for h in hogs:
            h.kill()
            h.wait()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--phases", nargs="+", default=list(PHASES), choices=PHASES)
    ap.add_argument("--others", type=int, nargs="+", default=[0, 1, 3])
    ap.add_argument("--seconds", type=float, default=20.0, help="timed seconds per measurement (after warm-up)")
    ap.add_argument("--child", choices=PHASES)
    ap.add_argument("--policy", action="store_true")
    ap.add_argument("--threads", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS + EXTRA_VARIANTS))
    ap.add_argument("--beside", choices=["hog", "self"], default="hog",
                    help="the other jobs: torch-default matmul loops (hog) or copies of the measured phase (self)")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    if a.child:
        return child(a.child, a.policy, a.seconds, a.threads)
    cores = len(os.sched_getaffinity(0))
    rows: dict = {}
    for phase in a.phases:
        for others in a.others:
            for variant in a.variants:  # side by side at each load level
                r = rows[phase, variant, others] = measure(phase, variant, others, a.seconds, a.beside)
                print(f"{phase:8s} {variant:14s} beside {others}: {r['unit_s'] * 1000:8.1f} ms/unit "
                      f"(threads {r['threads_start']}->{r['threads_end']}, {r['units']} units)", flush=True)
    print(f"\ncores: {cores}; x = against the same variant alone; share = the proportional share beside 3 "
          f"(4 jobs of {cores} threads each on {cores} cores: 4x)")
    print("| phase | variant | alone | beside 1 | beside 3 | beside 3 / share |")
    print("|---|---|---|---|---|---|")
    for phase in a.phases:
        for variant in a.variants:
            alone = rows.get((phase, variant, 0))
            cells = []
            for o in (1, 3):
                r = rows.get((phase, variant, o))
                cells.append(f"{r['unit_s'] * 1000:.0f} ms ({r['unit_s'] / alone['unit_s']:.1f}x)" if r and alone else "")
            r3 = rows.get((phase, variant, 3))
            share = f"{r3['unit_s'] / alone['unit_s'] / 4:.2f}" if r3 and alone else ""
            print(f"| {phase} | {variant} | {alone['unit_s'] * 1000:.0f} ms | {cells[0]} | {cells[1]} | {share} |"
                  if alone else f"| {phase} | {variant} | | | | |")
    if a.json:
        a.json.write_text(json.dumps({f"{p}|{v}|{o}": r for (p, v, o), r in rows.items()}, indent=1))


if __name__ == "__main__":
    main()
