"""CLI verbs for the lerobot ecosystem: ``wamkit export`` (a checkpoint as a lerobot pretrained
policy folder, served by the ``lerobot_policy_wamkit`` plugin in ``plugins/``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wamkit.cli import EXIT_OK, EXIT_USAGE, Command, count
from wamkit.core.hookspecs import hookimpl


def _export_args(p: argparse.ArgumentParser) -> None:
    p.description = ("Write a wamkit run (its newest checkpoint) or checkpoint folder as a lerobot pretrained-policy "
                     "folder: config.json (policy type 'wamkit'), model.safetensors, the pre/post-processor "
                     "pipelines with the run's normalisation, and the checkpoint's own files, so that "
                     "`lerobot-eval --policy.path=DIR`, lerobot's policy factory and `wamkit eval --checkpoint DIR` "
                     "all load it.")
    p.add_argument("--checkpoint", required=True, type=Path, metavar="RUN", help="a run directory or checkpoint folder")
    p.add_argument("--out", required=True, type=Path, metavar="DIR", help="the folder to write (must not exist)")
    p.add_argument("--n-action-steps", type=count(1), default=None, metavar="N",
                   help="actions executed per predicted chunk (default: the run's re-plan interval)")
    p.add_argument("--denoise-steps", type=count(1), default=10, metavar="N", help="Euler steps per chunk (10)")
    p.add_argument("--device", default="cpu", help="where lerobot loads the policy (cpu, cuda, ...; default cpu)")
    p.add_argument("--camera-size", type=int, nargs=2, default=None, metavar=("H", "W"),
                   help="the size every camera delivers, declared as the policy's image features (default: the "
                        "training dataset's camera sizes); images are fitted to the run's size as in training")
    p.add_argument("--rename", action="append", default=[], metavar="CAMERA=KEY",
                   help="the batch key a camera arrives under in the target env, when it is not "
                        "observation.images.CAMERA (e.g. top=observation.image for lerobot's pusht env); repeatable")
    p.add_argument("--overwrite", action="store_true", help="replace a previous export at --out")


def _export_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.eval.protocol import PolicyError

    try:
        from lerobot_policy_wamkit.export import export
    except ImportError as exc:
        print(f"wamkit export: the lerobot policy plugin is not installed ({exc}); `bash scripts/setup.sh` installs "
              f"plugins/lerobot_policy_wamkit", file=sys.stderr)
        return EXIT_USAGE
    rename: dict[str, str] = {}
    for item in args.rename:
        cam, sep, key = item.partition("=")
        if not sep or not cam or not key or cam in rename:
            why = ("expected CAMERA=KEY, e.g. top=observation.image" if not (sep and cam and key)
                   else f"camera {cam!r} renamed twice")
            print(f"wamkit export: --rename {item}: {why}", file=sys.stderr)
            return EXIT_USAGE
        rename[cam] = key
    try:
        cams = tuple(args.camera_size) if args.camera_size else None
        out = export(args.checkpoint, args.out, n_action_steps=args.n_action_steps, denoise_steps=args.denoise_steps,
                     device=args.device, overwrite=args.overwrite, cameras=cams, rename=rename)
    except (PolicyError, FileExistsError) as exc:
        print(f"wamkit export: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"wrote {out} (lerobot-eval --policy.path={out} ...)")
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("export", "a checkpoint as a lerobot pretrained policy folder (lerobot-eval --policy.path=DIR)",
                     _export_args, _export_run))
