"""Built-in CLI verbs: presets, plugins, check, masks, info, train."""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from importlib import metadata

from wamkit.cli import (EXIT_FAIL, EXIT_OK, EXIT_STOPPED, EXIT_USAGE, Command, add_config_args, config_from_args, count,
                        real)
from wamkit.core.hookspecs import hookimpl

# --------------------------------------------------------------------------- presets


def _presets_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="registered presets")
    show = sub.add_parser("show", help="the fully resolved YAML of a preset")
    show.add_argument("name")
    show.add_argument("--config", action="append", default=[], metavar="FILE")
    show.add_argument("--set", action="append", default=[], dest="sets", metavar="PATH=VALUE")


def _presets_run(args: argparse.Namespace) -> int:
    from wamkit.core.config.presets import dump_yaml, preset_data, resolve
    from wamkit.core.registry import registry

    reg = registry()
    if args.action == "list":
        rows = [(e.name, preset_data(e.name).get("description", ""), e.plugin) for e in reg.entries("preset")]
        width = max([len(r[0]) for r in rows] + [4])
        print(f"{'name'.ljust(width)}  description")
        for name, desc, plugin in rows:
            origin = "" if plugin.startswith("wamkit.") else f"  [{plugin}]"
            print(f"{name.ljust(width)}  {desc}{origin}")
        return EXIT_OK
    print(dump_yaml(resolve(args.name, args.config, args.sets)), end="")
    return EXIT_OK


# --------------------------------------------------------------------------- plugins


def _plugins_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--all", action="store_true",
                   help="also list entry-point plugins that WAMKIT_LOAD_PLUGINS kept from loading")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--allow-disabled", action="store_true",
                   help="exit 0 even when a plugin is disabled (by default a disabled plugin exits 1, so a "
                        "script or CI that lists the plugins notices)")


def plugin_table(include_unloaded: bool = False) -> list[dict]:
    from wamkit.core.registry import ENTRY_POINT_GROUP, registry

    reg = registry()
    rows = []
    for name, info in reg.plugins.items():
        rows.append({
            "name": name, "version": info.version, "module": info.module, "builtin": info.builtin,
            "loaded": info.error is None, "hooks": sorted(set(info.hooks)), "components": reg.contributed_by(name),
            "error": info.error,
        })
    if include_unloaded:
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            if ep.name not in reg.plugins:
                rows.append({"name": ep.name, "version": ep.dist.version if ep.dist else "unknown",
                             "module": ep.value, "builtin": False, "loaded": False, "hooks": [],
                             "components": {}, "error": None})
    return rows


def _plugins_run(args: argparse.Namespace) -> int:
    rows = plugin_table(args.all)
    disabled = [r["name"] for r in rows if r["error"]]
    status = EXIT_FAIL if disabled and not args.allow_disabled else EXIT_OK
    if args.json:
        print(json.dumps(rows, indent=2))
        return status
    for r in rows:
        tag = "built-in" if r["builtin"] else ("not loaded" if not r["loaded"] else r["module"])
        if r["error"]:
            tag = f"{r['module']}, DISABLED"
        print(f"{r['name']} {r['version']}  ({tag})")
        if r["error"]:
            print(f"    error: {r['error']}")
        for kind, names in r["components"].items():
            print(f"    {kind}: {', '.join(names)}")
    if status != EXIT_OK:
        print(f"wamkit plugins: disabled: {', '.join(disabled)} (see the error lines above; "
              f"--allow-disabled to exit 0)", file=sys.stderr)
    return status


# --------------------------------------------------------------------------- check


def _check_run(args: argparse.Namespace) -> int:
    from wamkit.core.plan import plan

    cfg = config_from_args(args)
    asm = plan(cfg, datasets=True)  # every check, all problems at once
    m = cfg.model
    targets = ", ".join(f"{n} ({t.type}, λ={t.weight:g})" for n, t in m.targets.items()) or "none"
    print(f"ok: {cfg.name} — size {m.size} (hidden {m.dims.hidden_dim}, {m.dims.num_layers} layers), "
          f"mask {m.mask_policy.type}, targets: {targets}")
    print("    tokens: " + ", ".join(f"{g.name}={g.length}" for g in asm.layout))
    return EXIT_OK


# --------------------------------------------------------------------------- masks


def _masks_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    show = sub.add_parser("show", help="render the attention mask of a preset")
    add_config_args(show, preset_required=True)
    show.add_argument("--png", metavar="FILE", help="also write the token-level mask as a PNG")
    show.add_argument("--layer", type=int, default=None, help="only the groups active at this layer")
    show.add_argument("--inference", action="store_true", help="only the groups that exist at inference")


def _masks_run(args: argparse.Namespace) -> int:
    from wamkit.core.masks import render_png, render_text, restrict
    from wamkit.core.plan import plan

    cfg = config_from_args(args)
    asm = plan(cfg, encoders=False)
    layout = asm.layout
    if args.layer is not None:
        layout = layout.at_layer(args.layer)
    if args.inference:
        layout = layout.for_inference()
    mask = restrict(asm.mask(), asm.layout, layout)
    title = f"{cfg.name}: mask policy {cfg.model.mask_policy.type} (rows: queries, columns: keys)"
    print(render_text(mask, layout, title))
    if args.png:
        render_png(mask, layout, args.png, title)
        print(f"wrote {args.png}")
    return EXIT_OK


# --------------------------------------------------------------------------- info


def _info_run(args: argparse.Namespace) -> int:
    import torch

    from wamkit import __version__
    from wamkit.core.registry import registry

    def v(pkg: str) -> str:
        try:
            return metadata.version(pkg)
        except metadata.PackageNotFoundError:
            return "not installed"

    print(f"wamkit {__version__}")
    print(f"python {platform.python_version()} ({sys.executable})")
    print(f"platform {platform.platform()}")
    for pkg in ("torch", "pydantic", "pluggy", "lerobot", "safetensors", "numpy", "metaworld", "mujoco"):
        print(f"{pkg} {v(pkg)}")
    cuda = torch.cuda.is_available()
    device = torch.cuda.get_device_name(0) if cuda else "cpu"
    print(f"torch device: {device} (cuda available: {cuda}, threads: {torch.get_num_threads()})")
    from wamkit.runtime.threads import available_cores, spin_setting

    print(f"cores available: {available_cores()}; OpenMP spinning: {spin_setting()}")
    reg = registry()
    print("plugins: " + ", ".join(f"{n} {i.version}" for n, i in reg.plugins.items()))
    return EXIT_OK


# --------------------------------------------------------------------------- train


def _train_args(p: argparse.ArgumentParser) -> None:
    add_config_args(p)
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its saved config and last checkpoint")
    p.add_argument("--stop-after", type=count(1), metavar="STEP",
                   help="stop with a checkpoint after this step (continue later with --resume)")
    p.add_argument("--steps", type=count(1), metavar="N",
                   help="with --resume: train to N steps in all (recorded in the run's changes.jsonl)")


def _train_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from wamkit.runtime.train import checkpoint as ck
    from wamkit.runtime.train.plot import plot_run
    from wamkit.runtime.train.trainer import RunRefused, Trainer, TrainingError

    if args.resume:
        if args.preset or args.config or args.sets:
            print("wamkit train: --resume continues from the run's saved config; drop --preset/--config/--set",
                  file=sys.stderr)
            return EXIT_USAGE
        run = Path(args.resume)
        cfg = ck.read_run_config(run)
    else:
        if not args.preset and not args.config:
            print("wamkit train: give --preset NAME or --config FILE (see `wamkit presets list`)", file=sys.stderr)
            return EXIT_USAGE
        cfg = config_from_args(args)
        run = Path(cfg.train.run_dir) / (cfg.train.name or cfg.name)
    try:
        trainer = Trainer(cfg, run, resume=bool(args.resume), steps=args.steps)
        n = sum(p.numel() for p in trainer.model.parameters())
        trainer._say(f"run {run}: {cfg.name}, {n / 1e6:.2f} M parameters, {len(trainer.dataset)} windows, "
                     f"{cfg.train.steps} steps x {cfg.train.batch_size * cfg.train.grad_accum * trainer.world} samples, "
                     f"device {trainer.device}")
        t0 = __import__("time").perf_counter()
        last = trainer.train(stop_after=args.stop_after)
        wall = __import__("time").perf_counter() - t0
    except RunRefused as exc:
        print(f"wamkit train: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except TrainingError as exc:
        print(f"wamkit train: {exc}", file=sys.stderr)
        return EXIT_FAIL
    if trainer.stopped_by:
        print(f"wamkit train: stopped by {trainer.stopped_by} after step {trainer.step}; checkpoint "
              f"{trainer.last_ckpt}; continue with `wamkit train --resume {run}`", file=sys.stderr)
        return EXIT_STOPPED
    if trainer.main:
        png = plot_run(run)
        print(f"done: {run} step {trainer.step}, loss {last.get('loss', float('nan')):.4f}, {wall:.0f} s; "
              f"checkpoint {trainer.last_ckpt}; curves {png}")
    return EXIT_OK


def _plot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run directory (runs/<name>)")
    p.add_argument("--out", help="PNG path (default: <run>/loss.png)")


def _plot_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.train.plot import plot_run

    try:
        print(f"wrote {plot_run(args.run, args.out)}")
    except (FileNotFoundError, ValueError) as exc:
        print(f"wamkit plot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("presets", "list presets or show one fully resolved", _presets_args, _presets_run))
    register(Command("plugins", "installed plugins and the components they contribute", _plugins_args, _plugins_run))
    register(Command("check", "validate a config without building the model", add_config_args, _check_run))
    register(Command("masks", "render a preset's attention mask", _masks_args, _masks_run))
    register(Command("info", "versions, plugins and device, for bug reports", lambda p: None, _info_run))
    register(Command("train", "train a preset (`wamkit train --preset mt-wam`)", _train_args, _train_run))
    register(Command("plot", "loss curves of a run as a PNG", _plot_args, _plot_run))
    register(Command("eval", "closed-loop success in simulation (`--suite robustness` for perturbations)",
                     _eval_args, _eval_run))


# --------------------------------------------------------------------------- eval


def _eval_args(p: argparse.ArgumentParser) -> None:
    from wamkit.runtime.eval.harness import DEFAULT_TASKS
    from wamkit.runtime.eval.perturb import AXES, LEVELS

    p.add_argument("--checkpoint", required=True, metavar="PATH",
                   help="wamkit run dir or checkpoint folder, a lerobot pretrained_model folder (or its "
                        "lerobot-train output dir), or `expert` (the simulator's scripted expert, an oracle)")
    from wamkit.core.registry import registry

    sims = registry().entries("simulator")
    p.add_argument("--env", default="metaworld", choices=[e.name for e in sims], metavar="SIMULATOR",
                   help="simulator, from the registered ones (`wamkit plugins` lists them): " +
                        "; ".join(f"{e.name}: {e.obj.summary().rstrip('.;')}" for e in sims) + " (default: metaworld)")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help=f"tasks to run (default: the simulator's own; on metaworld {' '.join(DEFAULT_TASKS)})")
    p.add_argument("--episodes", type=count(1), default=10, help="episodes per task and cell (default: 10)")
    p.add_argument("--first-episode", type=count(0), default=0, metavar="K",
                   help="index of the first episode (default: 0); on LIBERO episode k starts from init state k, "
                        "so this holds out the init states a dataset was recorded from")
    p.add_argument("--suite", default="standard", choices=["standard", "robustness"],
                   help="standard: the clean scene; robustness: clean + every perturbation axis and level")
    p.add_argument("--axes", nargs="+", default=list(AXES), choices=list(AXES), metavar="AXIS",
                   help=f"robustness axes (default: all of {', '.join(AXES)})")
    p.add_argument("--levels", nargs="+", type=int, default=list(LEVELS), choices=list(LEVELS),
                   help="perturbation levels (default: 1 2 3)")
    p.add_argument("--out", metavar="DIR", help="results dir (default: <run>/eval-<suite>, or runs/eval/<name>-<suite>)")
    p.add_argument("--workers", type=count(0), default=min(2, os.cpu_count() or 1),
                   help="parallel worker processes, each with the policy loaded once (0: in this process)")
    p.add_argument("--threads", type=count(1), help="torch threads per worker (default: CPU cores / workers); "
                                                 "keep workers x threads <= cores, oversubscribed CPUs thrash")
    p.add_argument("--batch", type=count(1), default=None,
                   help="wamkit checkpoints: episodes each worker runs in lockstep, re-planned in one batched "
                        "call (default: 8 where the simulator allows lockstep; 1: one episode at a time)")
    p.add_argument("--max-steps", type=count(1), default=None,
                   help="step limit per episode (default: the simulator's for each task; 200 on metaworld, 300 on "
                        "pusht, the suite's on libero: 280 / 280 / 300 / 520 / 400)")
    p.add_argument("--seed", type=count(0, 2**31 - 1), default=0, help="evaluation seed (episode seeds derive from it)")
    p.add_argument("--videos", type=count(0), default=1, help="episodes per task and cell saved as MP4 (default: 1)")
    p.add_argument("--replan", type=count(1), help="actions executed per chunk before re-planning "
                                                "(default: half the action horizon)")
    p.add_argument("--ensemble", type=real(0.0, 100.0), metavar="M",
                   help="temporal ensembling of overlapping chunks with weights exp(-M*i) (use with --replan 1)")
    p.add_argument("--denoise-steps", type=count(1, 1000), default=10, help="Euler steps of the action flow (default: 10)")
    p.add_argument("--compile", action="store_true", help="wamkit checkpoints: torch.compile the cached sampling (the "
                                                          "prefill and one denoising step as whole graphs; a C++ "
                                                          "compiler on the CPU; tens of seconds per worker first, "
                                                          "cached on disk by inductor for later runs)")
    p.add_argument("--device", default="cpu", help="torch device of the policy (default: cpu)")
    p.add_argument("--render", default="lazy", choices=["lazy", "every-step"],
                   help="lazy (default): a camera renders when the policy, a video or a perturbation reads it; "
                        "every-step: after every step (the same episodes, slower)")


def _eval_run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from wamkit.runtime.eval.harness import (EvalError, EvalSpec, PolicySpec, detect_kind, evaluate,
                                             suite_cells)
    from wamkit.runtime.eval.protocol import PolicyError

    from wamkit.core.registry import simulator

    sim = simulator(args.env)
    if args.tasks is None:
        args.tasks = list(sim.default_tasks)
    if args.batch is not None and args.batch > 1 and not sim.lockstep:
        print(f"wamkit eval: --batch {args.batch}: {args.env} runs one episode at a time in each worker (no "
              f"lockstep); --workers runs episodes side by side", file=sys.stderr)
    args.batch = 8 if args.batch is None else args.batch
    if args.max_steps is None and all(sim.task_max_steps(t) == sim.max_steps for t in args.tasks):
        args.max_steps = sim.max_steps  # one budget for all (recorded as a number); else each task's own
    try:
        kind = detect_kind(args.checkpoint)
        if args.episodes <= 0 or (args.max_steps is not None and args.max_steps <= 0):
            raise EvalError("--episodes and --max-steps must be positive")
        options: dict = {}
        if kind == "wamkit":
            options = {"device": args.device, "replan": args.replan, "ensemble": args.ensemble,
                       "denoise_steps": args.denoise_steps, **({"compile": True} if args.compile else {})}
        elif kind == "lerobot":
            options = {"device": args.device, **({"n_action_steps": args.replan} if args.replan else {})}
        policy = PolicySpec(kind, "" if kind == "expert" else str(Path(args.checkpoint).absolute()), options)
        spec = EvalSpec(env=args.env, tasks=tuple(args.tasks), episodes=args.episodes,
                        first_episode=args.first_episode, seed=args.seed,
                        max_steps=args.max_steps, cells=suite_cells(args.suite, tuple(args.axes), tuple(args.levels)),
                        videos=args.videos)
        if args.out:
            out = Path(args.out)
        elif kind == "wamkit" and (Path(args.checkpoint) / "config.yaml").is_file() \
                and not (Path(args.checkpoint) / "model.safetensors").is_file():  # a run folder, not a checkpoint
            out = Path(args.checkpoint) / f"eval-{args.suite}"
        else:
            out = Path("runs") / "eval" / f"{Path(args.checkpoint).name or kind}-{args.suite}"
        summary = evaluate(policy, spec, out, workers=args.workers, threads=args.threads, batch=args.batch,
                           render=args.render)
    except (EvalError, PolicyError, ValueError) as exc:
        from wamkit.cli.faults import is_plugin_fault

        if is_plugin_fault(exc, args):
            raise
        print(f"wamkit eval: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print((out / "summary.md").read_text(), end="")
    tp = summary["throughput"]
    print(f"results: {out} ({tp['episodes_run']} episodes in {tp['wall_s']} s, {tp['episodes_per_min']} episodes/min)")
    return EXIT_OK
