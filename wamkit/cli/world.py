"""Built-in CLI verbs for the world model: ``wamkit codec train`` (fit a data-fitted latent
codec now, with a report) and ``wamkit imagine`` (sample and show the predicted future)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wamkit.cli import EXIT_FAIL, EXIT_OK, EXIT_USAGE, Command, add_config_args, config_from_args
from wamkit.core.hookspecs import hookimpl


def _codec_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    train = sub.add_parser("train", help="fit the config's latent codec on its training data (cached)",
                           description="Fit a data-fitted latent codec (e.g. conv-vae with weights: null) on the "
                                       "config's datasets, store it in the cache (keyed by dataset content and codec "
                                       "config) and report reconstruction PSNR and throughput. Training does the same "
                                       "on first use.")
    add_config_args(train)
    train.add_argument("--force", action="store_true", help="fit again even when the cache has this codec")
    train.add_argument("--out", type=Path, default=None, metavar="FILE", help="also copy the weights here")


def _codec_run(args: argparse.Namespace) -> int:
    import shutil

    from wamkit.core.interfaces import FittedCodec
    from wamkit.core.registry import registry
    from wamkit.runtime.codec_cache import fitted_codec
    from wamkit.runtime.train.pipeline import open_dataset

    cfg = config_from_args(args)
    lc = cfg.model.latent_codec
    cls = registry().get("latent_codec", lc.type)
    if not issubclass(cls, FittedCodec):
        fitting = [n for n in registry().names("latent_codec") if issubclass(registry().get("latent_codec", n),
                                                                             FittedCodec)]
        print(f"wamkit codec: model.latent_codec {lc.type!r} has nothing to fit (codecs fitted on data: "
              f"{', '.join(fitting) or 'none'})", file=sys.stderr)
        return EXIT_USAGE
    if lc.weights is not None:
        print(f"wamkit codec: model.latent_codec.weights already names {lc.weights}; set it to null to fit",
              file=sys.stderr)
        return EXIT_USAGE
    log = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    from wamkit.runtime.threads import apply_policy

    log(apply_policy(cfg.train.threads)[2])  # the fit follows the training's thread policy
    ds, _ = open_dataset(cfg, log=log)
    path, report = fitted_codec(cfg, ds, log, force=args.force)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, args.out)
    print(str(args.out or path))
    for k, v in report.items():
        print(f"    {k}: {v:.4g}" if isinstance(v, float) else f"    {k}: {v}")
    return EXIT_OK


def _imagine_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, metavar="RUN",
                   help="a run folder (its last checkpoint) or one checkpoint folder")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="output folder (default: RUN/imagine)")
    p.add_argument("--clips", type=int, default=8, help="windows to imagine, spread over the data (default 8)")
    p.add_argument("--split", choices=["heldout", "train"], default="heldout",
                   help="held-out episodes (a demo build with another seed, or --data) or the run's training data")
    p.add_argument("--data", default=None, metavar="ROOT", help="held-out LeRobot dataset (runs on their own data)")
    p.add_argument("--mode", choices=["world", "joint"], default="world",
                   help="world: the future video alone (what it reads under the mask); joint: video and actions together")
    p.add_argument("--seed", type=int, default=0, help="seed of the initial noise")
    p.add_argument("--steps", type=int, default=10, help="Euler steps")


def _imagine_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.eval.policy import PolicyError, resolve_checkpoint
    from wamkit.runtime.imagine import imagine

    if args.clips < 1 or args.steps < 1:
        print("wamkit imagine: --clips and --steps must be >= 1", file=sys.stderr)
        return EXIT_USAGE
    try:
        run, _ = resolve_checkpoint(args.checkpoint)
    except PolicyError as exc:
        print(f"wamkit imagine: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = args.out or run / "imagine"
    try:
        rows = imagine(Path(args.checkpoint), out, clips=args.clips, split=args.split, mode=args.mode, seed=args.seed,
                       steps=args.steps, data_root=args.data, log=lambda m: print(m, file=sys.stderr))
    except ValueError as exc:
        from wamkit.cli.faults import is_plugin_fault

        if is_plugin_fault(exc, args):
            raise
        print(f"wamkit imagine: {exc}", file=sys.stderr)
        return EXIT_FAIL
    for r in rows:
        print(f"{r['clip']}: episode {r['episode']} frame {r['frame']}: mse {r['mse']:.4f} "
              f"(copy current frame {r['copy_current_mse']:.4f})")
    summary = json.loads((out / "imagine.json").read_text())
    print(f"mean mse {summary['mean_mse']:.4f} vs copy {summary['mean_copy_current_mse']:.4f} "
          f"(the codec's own reconstruction {summary['mean_codec_mse']:.4f}); wrote {out}")
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("codec", "fit a data-fitted latent codec now (`wamkit codec train --preset mt-wam`)",
                     _codec_args, _codec_run))
    register(Command("imagine", "sample the future video of a checkpoint: PNG strips, MP4s, per-clip MSE",
                     _imagine_args, _imagine_run))
