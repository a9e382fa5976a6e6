"""Built-in CLI verb ``wamkit data``: build and inspect datasets (``wamkit data demo``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wamkit.cli import EXIT_FAIL, EXIT_OK, EXIT_USAGE, Command
from wamkit.core.config.presets import ConfigError
from wamkit.core.hookspecs import hookimpl


def _data_args(p: argparse.ArgumentParser) -> None:
    from wamkit.runtime.data.demo import DEFAULT_CAMERAS, DEFAULT_TASKS

    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    demo = sub.add_parser(
        "demo", help="build (once) the Meta-World scripted-expert demo dataset",
        description="Roll out Meta-World's scripted experts and write a LeRobot v3.0 dataset; "
                    "an existing complete build with the same parameters is reused.")
    demo.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), metavar="TASK",
                      help=f"Meta-World v3 tasks (default: {' '.join(DEFAULT_TASKS)})")
    demo.add_argument("--episodes", type=int, default=10, help="successful episodes per task (default: 10)")
    demo.add_argument("--seed", type=int, default=0, help="rollout seed; the build is deterministic under it")
    demo.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="dataset folder (default: $WAMKIT_DATA or ~/.cache/wamkit/datasets, "
                           "metaworld-demo-<hash of the parameters>)")
    demo.add_argument("--depth", action="store_true", help="also store a depth video per camera")
    demo.add_argument("--image-size", type=int, nargs=2, default=[64, 64], metavar=("H", "W"),
                      help="rendered height and width per camera (default: 64 64)")
    demo.add_argument("--cameras", nargs="+", default=list(DEFAULT_CAMERAS), metavar="CAMERA",
                      help=f"MuJoCo cameras (default: {' '.join(DEFAULT_CAMERAS)}; gripperPOV is stored as 'gripper')")
    demo.add_argument("--max-steps", type=int, default=150, help="steps before a rollout counts as failed")
    demo.add_argument("--force", action="store_true", help="rebuild even when a complete dataset is there")
    demo.add_argument("--no-progress", action="store_true", help="no progress bar")
    pusht = sub.add_parser(
        "pusht", help="record a Push-T dataset (gym-pusht, a scripted pusher) through lerobot's API",
        description="Roll out a scripted pusher in gym-pusht's Push-T and write the successful episodes as a "
                    "LeRobot v3.0 dataset (one 'top' camera, 2-d state and action, 10 fps).")
    pusht.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset folder to create")
    pusht.add_argument("--episodes", type=int, default=20, help="successful episodes to keep (default: 20)")
    pusht.add_argument("--seed", type=int, default=0, help="rollout i starts from seed + i (default: 0)")
    pusht.add_argument("--image-size", type=int, nargs=2, default=[96, 96], metavar=("H", "W"),
                       help="rendered height and width (default: 96 96)")
    pusht.add_argument("--max-steps", type=int, default=300, help="steps before a rollout counts as failed")
    pusht.add_argument("--force", action="store_true", help="replace an earlier Push-T build at --out")
    libero = sub.add_parser(
        "libero", help="record a LIBERO dataset (the scripted expert) through lerobot's API, in lerobot's LIBERO layout",
        description="Roll out the scripted LIBERO expert (episode k of a task from its official init state k) and "
                    "write the successful episodes as a LeRobot v3.0 dataset in lerobot's LIBERO layout "
                    "(observation.images.image / image2, 8-d state, 7-d action, 20 fps).")
    libero.add_argument("--out", type=Path, required=True, metavar="DIR", help="dataset folder to create")
    libero.add_argument("--suite", default=None, help="LIBERO suite (default: libero_object, or the suite --tasks names)")
    libero.add_argument("--tasks", nargs="+", default=None, metavar="ID",
                        help="task ids of the suite, as 3 or, like `wamkit eval --tasks`, libero_object/3 (default: all)")
    libero.add_argument("--episodes", type=int, default=5, help="rollouts per task, init states 0.. (default: 5)")
    libero.add_argument("--first-episode", type=int, default=0, metavar="K",
                        help="start at init state K (a held-out set: 10 for the states `wamkit eval --first-episode 10` "
                             "evaluates from, when training used 0..9)")
    libero.add_argument("--image-size", type=int, nargs=2, default=[128, 128], metavar=("H", "W"),
                        help="rendered height and width of both cameras (default: 128 128)")
    libero.add_argument("--force", action="store_true", help="replace an earlier LIBERO build at --out")
    lerobot_cfg = sub.add_parser(
        "libero-lerobot", help="LIBERO's init states in the format lerobot's LIBERO env loads (for lerobot-eval)",
        description="Write every LIBERO suite's official init states as the .pruned_init files lerobot's LIBERO env "
                    "loads (the package ships them as .npz) and a LIBERO path config pointing at them; then "
                    "`LIBERO_CONFIG_PATH=DIR lerobot-eval --env.type=libero ...` runs the episodes "
                    "`wamkit eval --env libero` runs.")
    lerobot_cfg.add_argument("--out", type=Path, default=None, metavar="DIR",
                             help="folder to write (default: ~/.cache/wamkit/libero-lerobot; replaced if there)")
    inspect = sub.add_parser(
        "inspect", help="a LeRobot dataset's features and the config overlay that trains on it",
        description="Read a LeRobot dataset's metadata (meta/info.json; no video is decoded), print its cameras, "
                    "vector features, fps, episodes and tasks, and the data overlay (YAML) that trains on it: "
                    "`wamkit data inspect ROOT --write overlay.yaml`, then `wamkit train --preset fast-wam "
                    "--config overlay.yaml`.")
    inspect.add_argument("root", type=Path, help="the dataset folder (holds meta/info.json), or a repo id "
                                                 "(org/name) found in lerobot's caches")
    inspect.add_argument("--repo-id", default="local/dataset", help="the dataset's repo id (a label offline)")
    inspect.add_argument("--write", type=Path, default=None, metavar="FILE", help="also write the overlay here")
    inspect.add_argument("--horizon-s", type=float, default=None, metavar="S",
                         help="the action horizon in seconds (data.horizon_s) instead of 16 actions")
    inspect.add_argument("--video-fps", type=float, default=None, metavar="F",
                         help="the predicted video's frame rate (data.video_fps) instead of every 4th frame")


def _window(overlay: dict, fps: float):
    """The ``data`` section the overlay gives under the fast-wam preset, horizons in seconds resolved."""
    from wamkit.core.config.presets import deep_merge, preset_data, validate
    from wamkit.core.plan import follow_seconds

    return follow_seconds(validate(deep_merge(preset_data("fast-wam"), overlay)), fps).data


def _inspect_run(args: argparse.Namespace) -> int:
    import yaml

    from wamkit.core.datasets import DatasetInfoError, read_info, suggest_overlay
    from wamkit.core.hub_cache import cached_dataset, looks_like_repo_id

    repo_id = args.repo_id
    by_id = looks_like_repo_id(str(args.root))
    if by_id:  # a repo id: where lerobot keeps it
        found, looked = cached_dataset(str(args.root))
        if found is None:
            print(f"wamkit data inspect: no folder {args.root}, and no dataset {str(args.root)!r} in lerobot's "
                  f"caches (looked in {', '.join(map(str, looked))})", file=sys.stderr)
            return EXIT_USAGE
        repo_id, args.root = (str(args.root) if repo_id == "local/dataset" else repo_id), found
    try:
        info = read_info(args.root)
        overlay = suggest_overlay(info, repo_id)
        if by_id:  # the overlay names the dataset as lerobot does: found in the cache on any machine
            overlay["data"]["datasets"] = [{"repo_id": repo_id}]
    except DatasetInfoError as exc:
        print(f"wamkit data inspect: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{info.root}  (LeRobot {info.version}, {info.fps:g} fps, {info.total_episodes} episodes, "
          f"{info.total_frames} frames)")
    for cam, (h, w) in info.cameras.items():
        print(f"    camera  {cam}: {h}x{w}")
    for key, width in info.vectors().items():
        if not key.startswith("observation.images."):
            ft = info.features[key]
            names = ft.get("names")
            named = f"  {names}" if isinstance(names, list) and len(names) == width else ""
            print(f"    vector  {key}: {ft.get('dtype')} [{width}]{named}")
    if info.tasks:
        shown = ", ".join(repr(t) for t in info.tasks[:5]) + (", ..." if len(info.tasks) > 5 else "")
        print(f"    tasks   {len(info.tasks)}: {shown}")
    d = overlay["data"]
    for field, frames in (("horizon_s", "num_frames"), ("video_fps", "video_stride")):
        if getattr(args, field) is not None:  # the seconds replace the frame counts
            d.pop(frames)
            d[field] = getattr(args, field)
    try:
        window = _window(overlay, info.fps)
    except ConfigError as exc:
        print(f"wamkit data inspect: {exc}", file=sys.stderr)
        return EXIT_USAGE
    h, w = next(iter(info.cameras.values()))
    print(f"# overlay: every camera at {d['image_size'][0]}x{d['image_size'][1]} (from {h}x{w}: the multiple of 16 "
          f"nearest its aspect ratio; data.resize=pad fits the rest), chunks of {window.num_frames - 1} actions = "
          f"{(window.num_frames - 1) / info.fps:g} s at {info.fps:g} fps, video every {window.video_stride} frames"
          f"{'' if 'horizon_s' in d else ' (--horizon-s S: give the horizon in seconds)'}")
    text = yaml.safe_dump(overlay, sort_keys=False)
    print(text, end="")
    if args.write:
        args.write.write_text(text)
        print(f"# wrote {args.write}: wamkit train --preset fast-wam --config {args.write}")
    return EXIT_OK


def _pusht_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.data.pusht import build_pusht_dataset, read_marker

    if args.episodes <= 0 or args.max_steps <= 0 or min(args.image_size) <= 0 or max(args.image_size) > 1024:
        print("wamkit data pusht: --episodes and --max-steps must be positive, --image-size H W within 1..1024",
              file=sys.stderr)
        return EXIT_USAGE

    def progress(i: int, attempts: int, frames: int) -> None:
        print(f"    episode {i}: {frames} frames ({attempts} rollouts so far)", file=sys.stderr, flush=True)

    try:
        out = build_pusht_dataset(args.out, episodes=args.episodes, seed=args.seed, image_size=tuple(args.image_size),
                                  max_steps=args.max_steps, overwrite=args.force, on_episode=progress)
    except (FileExistsError, RuntimeError) as exc:
        print(f"wamkit data pusht: {exc}", file=sys.stderr)
        return EXIT_USAGE
    rec = read_marker(out) or {}
    if rec.get("episodes", 0) < args.episodes:
        print(f"wamkit data pusht: only {rec.get('episodes')} of {args.episodes} episodes succeeded in "
              f"{rec.get('attempts')} rollouts (kept those)", file=sys.stderr)
    print(f"{out}\n    {rec.get('repo_id')}: {rec.get('episodes')} episodes ({rec.get('attempts')} rollouts), "
          f"{rec.get('frames')} frames, {rec.get('fps')} fps, {rec.get('build_seconds')} s")
    return EXIT_OK


def _libero_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.data.libero import build_libero_dataset, read_marker
    from wamkit.runtime.eval.libero_tasks import LiberoError

    if args.episodes <= 0 or args.first_episode < 0 or min(args.image_size) <= 0 or max(args.image_size) > 1024:
        print("wamkit data libero: --episodes must be positive, --first-episode at least 0, "
              "--image-size H W within 1..1024", file=sys.stderr)
        return EXIT_USAGE

    def progress(task: str, k: int, ok: bool, frames: int) -> None:
        print(f"    {task} init state {k}: {'success' if ok else 'fail'} in {frames} steps", file=sys.stderr, flush=True)

    try:
        suite, tasks = libero_task_ids(args.suite, args.tasks)
        out = build_libero_dataset(args.out, suite=suite, tasks=tasks, episodes=args.episodes,
                                   image_size=tuple(args.image_size), first_episode=args.first_episode,
                                   overwrite=args.force, on_episode=progress)
    except (FileExistsError, RuntimeError, ValueError, LiberoError) as exc:
        print(f"wamkit data libero: {exc}", file=sys.stderr)
        return EXIT_USAGE
    rec = read_marker(out) or {}
    print(f"wrote {out}: {rec.get('repo_id')}, {rec.get('episodes')} of {rec.get('attempts')} rollouts succeeded, "
          f"{rec.get('frames')} frames, {rec.get('fps')} fps, {rec.get('build_seconds')} s")
    return EXIT_OK


def libero_task_ids(suite: str | None, tasks: list[str] | None) -> tuple[str, list[int] | None]:
    """``(suite, task ids)`` from ``--suite`` and ``--tasks`` given as ``3`` or ``libero_object/3``; a
    ``--tasks`` suite must be one, and ``--suite``'s when both are given."""
    named = {t.partition("/")[0] for t in tasks or [] if "/" in t}
    if len(named) > 1 or (named and suite is not None and named != {suite}):
        raise ValueError(f"--tasks {' '.join(tasks or [])}: one dataset records one suite "
                         f"({', '.join(sorted(named | ({suite} if suite else set())))} given)")
    suite = suite or (named.pop() if named else "libero_object")
    if tasks is None:
        return suite, None
    ids = [t.rpartition("/")[2] for t in tasks]
    bad = [t for t, i in zip(tasks, ids) if not i.isdigit()]
    if bad:
        raise ValueError(f"--tasks {' '.join(bad)}: give task ids, as 3 or {suite}/3")
    return suite, [int(i) for i in ids]


def _libero_lerobot_run(args: argparse.Namespace) -> int:
    from wamkit.runtime.eval.libero_lerobot import write_lerobot_config
    from wamkit.runtime.eval.libero_tasks import LiberoUnavailable

    try:
        out, n = write_lerobot_config(args.out)
    except LiberoUnavailable as exc:
        print(f"wamkit data libero-lerobot: {exc}", file=sys.stderr)
        return EXIT_FAIL
    print(f"{out}: {n} init-state files in lerobot's format\n"
          f"    LIBERO_CONFIG_PATH={out} lerobot-eval --env.type=libero --env.task=libero_object ...")
    return EXIT_OK


def _data_run(args: argparse.Namespace) -> int:
    if args.action == "inspect":
        return _inspect_run(args)
    if args.action == "pusht":
        return _pusht_run(args)
    if args.action == "libero":
        return _libero_run(args)
    if args.action == "libero-lerobot":
        return _libero_lerobot_run(args)
    from wamkit.runtime.data.demo import REPO_ID, DemoBuildError, ensure_demo_dataset, read_marker

    try:
        out = ensure_demo_dataset(
            root=args.out, progress=not args.no_progress, force=args.force, tasks=args.tasks,
            episodes=args.episodes, seed=args.seed, image_size=tuple(args.image_size), cameras=args.cameras,
            depth=args.depth, max_steps=args.max_steps)
    except (FileExistsError, DemoBuildError) as exc:
        print(f"wamkit data: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("wamkit data: interrupted; the partial build was removed", file=sys.stderr)
        return 130
    rec = read_marker(out) or {}
    print(f"{out}")
    print(f"    {REPO_ID}: {rec.get('episodes')} episodes, {rec.get('frames')} frames, "
          f"{len(rec.get('per_task', {}))} tasks, {rec.get('fps')} fps")
    for task, n in rec.get("per_task", {}).items():
        print(f"    {task}: {n['episodes']} episodes ({n['attempts']} rollouts)")
    return EXIT_OK


@hookimpl
def register_commands(register):
    register(Command("data", "build and inspect datasets (`wamkit data demo`, `wamkit data pusht`, `wamkit data libero`, `wamkit data libero-lerobot`, "
                             "`wamkit data inspect ROOT`)", _data_args, _data_run))
