"""The embedded Meta-World demo dataset: scripted-expert rollouts written as LeRobot v3.0.

:func:`build_demo_dataset` rolls out Meta-World's scripted expert
(``metaworld.policies.ENV_POLICY_MAP``) on a few v3 tasks, keeps only successful episodes,
renders two cameras per step at a small resolution and writes a LeRobot v3.0 dataset
(``repo_id`` :data:`REPO_ID`, :data:`FPS` fps) that ``LeRobotDataset(REPO_ID, root=...)``
reopens offline. :func:`ensure_demo_dataset` builds it once under
:func:`default_demo_root` and reuses it afterwards.

Schema (``H, W = image_size``; ``<cam>`` is :data:`CAMERA_KEYS` of a MuJoCo camera name,
``gripperPOV`` → ``gripper``, other names unchanged):

=================================  =======  ===========  ==========================================
key                                dtype    shape        content
=================================  =======  ===========  ==========================================
``observation.images.<cam>``       video    (H, W, 3)    uint8 RGB, AV1 (LeRobot's default encoder)
``observation.depth.<cam>``        video    (H, W, 1)    only with ``depth=True``: metric depth,
                                                         12-bit log-quantised, lossless HEVC
``observation.state``              float32  (4,)         hand x, y, z and gripper opening (obs[:4])
``action``                         float32  (4,)         the expert's action, clipped to [-1, 1]
``next.reward``                    float32  (1,)         Meta-World reward after the action
``next.success``                   bool     (1,)         task solved after the action
``task``                           str                   one instruction per task (:data:`TASK_TEXT`)
=================================  =======  ===========  ==========================================

Frame ``t`` pairs the observation rendered *before* action ``t`` with that action. Recording
stops :data:`POST_SUCCESS_STEPS` steps after the first success, so every episode ends with
``next.success`` true for its last ``POST_SUCCESS_STEPS + 1`` frames.

Depth is stored the way LeRobot 0.6.1 stores depth maps (``info["is_depth_map"]``, see
``lerobot/datasets/depth_utils.py``): float metres in, 12-bit log-quantised codes in a
lossless HEVC ``gray12le`` stream, decoded by pyav to float32 millimetres ``[1, H, W]``. The
quantiser range is 0.01–:data:`DEPTH_MAX_M` m (the scene is within ~2.5 m; MuJoCo's far plane,
~113 m, is clipped to it), which keeps the round-trip error under 1 mm. LeRobot reopens these
streams as depth (``meta.depth_keys``, decoded by pyav, ``delta_timestamps`` and ``*_is_pad``
work, stats skip the /255 of RGB), so no custom float or uint16 storage is needed. Depth
lives under ``observation.depth.*`` so that ``observation.images.*`` holds only RGB cameras.
(LeRobot returns the ``(1,)`` features, ``next.*``, as scalars per frame.)

Corner cameras (``corner``, ``corner2``–``corner4``) have their up axis pointing down, so they
render rotated by 180°: their frames are rotated back (rows *and* columns flipped; flipping
only rows would mirror the scene). This is the same correction as LeRobot's Meta-World env
for ``corner2``; use :func:`orient` on live renders (evaluation) so they match the data.

Determinism: the Meta-World goal variations come from ``MT1(task, seed=seed)``, and every
attempt picks its variation and ``reset(seed=...)`` from
``SeedSequence([seed, task index, attempt])``; the expert and the simulator are
deterministic, so the same parameters give identical actions and states.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from wamkit.core.datasets import DEMO_FPS
from wamkit.runtime.sim.metaworld import (  # noqa: F401
    CAMERA_KEYS,
    DEFAULT_CAMERAS,
    DEPTH_MAX_M,
    ROTATED_CAMERAS,
    TASK_TEXT,
    TaskSim,
    camera_key,
    orient,
    quiet,
    task_text,
)

REPO_ID = "wamkit/metaworld-demo"
FPS = DEMO_FPS
MARKER = "wamkit_demo.json"
"""Written last inside the dataset folder: present ⇔ the build completed."""
BUILD_VERSION = 2
"""Bumped when the recording changes, so cached datasets under old hashes are not reused.
2: positions recomputed after each reset (:meth:`TaskSim.reset`), so frame 0 no longer shows the
previous episode's goal and the recorder steps the physics exactly as evaluation does."""
POST_SUCCESS_STEPS = 5
MAX_ATTEMPTS_FACTOR = 3
"""At most ``MAX_ATTEMPTS_FACTOR * episodes + 5`` rollouts per task."""
MIN_IMAGE_SIZE = 32
"""SVT-AV1 (LeRobot's default RGB encoder) dies with SIGFPE on frames under ~25 px wide."""

DEFAULT_TASKS = ("reach-v3", "push-v3", "button-press-topdown-v3", "drawer-open-v3", "door-open-v3")
STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper"]
ACTION_NAMES = ["delta_x", "delta_y", "delta_z", "gripper"]


# --------------------------------------------------------------------------- parameters


def demo_params(
    tasks: Sequence[str] = DEFAULT_TASKS,
    episodes: int = 10,
    seed: int = 0,
    image_size: Sequence[int] = (64, 64),
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    depth: bool = False,
    max_steps: int = 150,
) -> dict[str, Any]:
    """The normalised build parameters (what the cache hash covers)."""
    tasks, cameras = tuple(tasks), tuple(cameras)
    size = tuple(int(x) for x in image_size)
    if not tasks:
        raise ValueError("demo dataset: give at least one task")
    if episodes <= 0 or max_steps <= 0:
        raise ValueError(f"demo dataset: episodes ({episodes}) and max_steps ({max_steps}) must be positive")
    if len(size) != 2 or min(size) < MIN_IMAGE_SIZE:
        raise ValueError(f"demo dataset: image_size must be (height, width), each at least {MIN_IMAGE_SIZE} "
                         f"(the AV1 encoder, SVT-AV1, crashes on narrower frames); got {image_size!r}")
    keys = [camera_key(c) for c in cameras]
    if not cameras or len(set(keys)) != len(keys):
        raise ValueError(f"demo dataset: cameras must be distinct and non-empty, got {cameras!r}")
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"demo dataset: duplicate task in {tasks!r}")
    return {"tasks": list(tasks), "episodes": int(episodes), "seed": int(seed), "image_size": list(size),
            "cameras": list(cameras), "depth": bool(depth), "max_steps": int(max_steps),
            "build_version": BUILD_VERSION}


def params_hash(params: dict[str, Any]) -> str:
    blob = json.dumps(params, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:10]


def default_demo_root(**params: Any) -> Path:
    """``${WAMKIT_DATA:-~/.cache/wamkit/datasets}/metaworld-demo-<hash of the build parameters>``."""
    base = os.environ.get("WAMKIT_DATA") or os.path.join("~", ".cache", "wamkit", "datasets")
    return Path(base).expanduser() / f"metaworld-demo-{params_hash(demo_params(**params))}"


def features(image_size: Sequence[int], cameras: Sequence[str], depth: bool) -> dict[str, dict]:
    """The LeRobot feature spec of the demo dataset."""
    h, w = (int(x) for x in image_size)
    names = ["height", "width", "channels"]
    feats: dict[str, dict] = {}
    for cam in cameras:
        feats[f"observation.images.{camera_key(cam)}"] = {"dtype": "video", "shape": (h, w, 3), "names": names}
    if depth:
        for cam in cameras:
            feats[f"observation.depth.{camera_key(cam)}"] = {
                "dtype": "video", "shape": (h, w, 1), "names": names, "info": {"is_depth_map": True}}
    feats["observation.state"] = {"dtype": "float32", "shape": (4,), "names": STATE_NAMES}
    feats["action"] = {"dtype": "float32", "shape": (4,), "names": ACTION_NAMES}
    feats["next.reward"] = {"dtype": "float32", "shape": (1,), "names": None}
    feats["next.success"] = {"dtype": "bool", "shape": (1,), "names": None}
    return feats


def _log(msg: str) -> None:
    print(f"wamkit: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- rollouts


def build_workers(episodes: int) -> int:
    """Rollout processes for a build of ``episodes``: the available cores (at most 4), none for a
    build of under 4 episodes (the workers' start-up would cost more than they save)."""
    from wamkit.runtime.threads import available_cores

    return 0 if episodes < 4 else min(4, available_cores())


def episode_seed(seed: int, task_index: int, attempt: int) -> int:
    return int(np.random.SeedSequence([seed, task_index, attempt]).generate_state(1)[0])


@contextlib.contextmanager
def _quiet_encoders() -> Iterator[None]:
    """Keep the encoders' banners and the datasets "Map" bars off the terminal during a build.

    SVT-AV1 (RGB) logs at info level unless ``SVT_LOG`` says otherwise (1 = errors only);
    x265 (depth) gets ``log-level=error`` in its params. Errors still show.
    """
    import datasets

    set_svt = "SVT_LOG" not in os.environ
    if set_svt:
        os.environ["SVT_LOG"] = "1"
    bars = datasets.utils.logging.is_progress_bar_enabled()
    datasets.utils.logging.disable_progress_bar()
    try:  # libav's muxer notes ("Starting second pass: moving the moov atom"): PyAV's level, and
        # libav's own for when lerobot hands logging back to FFmpeg's printing callback
        import av.logging as av_log

        av_level = av_log.get_level()
        av_log.set_level(av_log.ERROR)
        av_log.set_libav_level(av_log.ERROR)
    except (ImportError, AttributeError):
        av_log = None
    try:
        yield
    finally:
        if av_log is not None:
            av_log.set_level(av_level)
            av_log.set_libav_level(av_log.INFO)  # FFmpeg's default
        if set_svt:
            os.environ.pop("SVT_LOG", None)
        if bars:
            datasets.utils.logging.enable_progress_bar()


# --------------------------------------------------------------------------- building


def _tmp_dir(out: Path) -> Path:
    return out.parent / f".{out.name}.tmp-{os.getpid()}-{time.monotonic_ns() % 10**9}"


def _remove_stale_tmp(out: Path) -> None:
    """Temp folders of builds whose process is gone (killed hard, no cleanup ran)."""
    for p in out.parent.glob(f".{out.name}.tmp-*"):
        try:
            pid = int(p.name.rsplit(".tmp-", 1)[1].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except (ValueError, IndexError, PermissionError):
            continue


def move_into_place(tmp: Path, out: Path) -> None:
    """Rename the finished build ``tmp`` to ``out``; an existing ``out`` is swapped out first, then dropped."""
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


def read_marker(root: Path) -> dict[str, Any] | None:
    """The build record of a complete demo dataset at ``root``, else ``None``."""
    try:
        return json.loads((Path(root) / MARKER).read_text())
    except (OSError, ValueError):
        return None


def _check_replaceable(out: Path, overwrite: bool) -> None:
    """Only an empty folder or a complete demo dataset (its marker) is ever replaced."""
    if not out.exists():
        return
    if not overwrite:
        raise FileExistsError(f"demo dataset: {out} already exists (pass overwrite=True to rebuild)")
    if not out.is_dir() or (read_marker(out) is None and any(out.iterdir())):
        raise FileExistsError(f"demo dataset: {out} exists and is not a demo dataset; "
                              "refusing to replace it (remove it or choose another folder)")


class DemoBuildError(RuntimeError):
    """The scripted experts gave no episode to keep (too few ``max_steps``): nothing was written."""


def build_demo_dataset(
    out: Path,
    tasks: Sequence[str] = DEFAULT_TASKS,
    episodes: int = 10,
    seed: int = 0,
    image_size: Sequence[int] = (64, 64),
    cameras: Sequence[str] = DEFAULT_CAMERAS,
    depth: bool = False,
    max_steps: int = 150,
    progress: bool = True,
    *,
    overwrite: bool = False,
    on_episode: Callable[[str, int, int], None] | None = None,
    workers: int | None = None,
) -> Path:
    """Roll out the scripted experts and write the demo dataset at ``out``; returns ``out``.

    ``episodes`` successful episodes per task; failed rollouts are retried with new seeds,
    at most ``MAX_ATTEMPTS_FACTOR * episodes + 5`` per task (a shortfall is reported on
    stderr and recorded in the marker). The dataset is built in a temp folder next to
    ``out`` and renamed at the end, so an interrupted build leaves nothing at ``out``.
    ``on_episode(task, episode_index, num_frames)`` is called after each saved episode.
    An existing ``out`` is an error unless ``overwrite``, and even then only an empty folder
    or a complete demo dataset is replaced. ``workers``: processes that roll out ahead while
    this one encodes (:mod:`wamkit.runtime.data.rollouts`; the same dataset whatever the
    number; default :func:`build_workers`).
    """
    params = demo_params(tasks, episodes, seed, image_size, cameras, depth, max_steps)
    out = Path(out).expanduser().absolute()
    _check_replaceable(out, overwrite)
    out.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_tmp(out)
    tmp = _tmp_dir(out)
    t0 = time.perf_counter()

    from lerobot.configs.video import DepthEncoderConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    ds = None
    try:
        depth_encoder = DepthEncoderConfig(depth_min=0.01, depth_max=DEPTH_MAX_M,
                                           extra_options={"x265-params": "lossless=1:log-level=error"})
        ds = LeRobotDataset.create(REPO_ID, FPS, features(params["image_size"], params["cameras"], depth),
                                   root=tmp, use_videos=True, robot_type="sawyer", depth_encoder=depth_encoder)
        total = len(params["tasks"]) * episodes
        bar = tqdm(total=total, desc="demo episodes", unit="ep", disable=not progress, file=sys.stderr)
        episode_log: list[dict[str, Any]] = []
        ep_index = 0
        num_frames = 0
        from wamkit.runtime.data.rollouts import RolloutPool

        pool = RolloutPool(params, build_workers(total) if workers is None else workers, POST_SUCCESS_STEPS)
        limit = MAX_ATTEMPTS_FACTOR * episodes + 5
        names = params["tasks"]
        plan = [(task, iter([episode_seed(seed, ti, a) for a in range(limit)])) for ti, task in enumerate(names)]
        per_task = {task: {"episodes": 0, "attempts": 0} for task in names}
        with quiet(), _quiet_encoders(), bar, contextlib.closing(pool):
            runs = pool.run(plan, episodes)
            try:
                for ti, ep_seed, frames in runs:
                    task, counts = names[ti], per_task[names[ti]]
                    counts["attempts"] += 1
                    if frames is None:
                        bar.set_postfix_str(f"{task}: {counts['attempts'] - counts['episodes']} failed")
                        continue
                    for f in frames:
                        ds.add_frame(f)
                    # serial encoding: forking this multi-threaded process (EGL, torch) per
                    # episode is slower here and not fork-safe
                    ds.save_episode(parallel_encoding=False)
                    counts["episodes"] += 1
                    num_frames += len(frames)
                    episode_log.append({"task": task, "seed": ep_seed, "frames": len(frames)})
                    bar.update(1)
                    bar.set_postfix_str(task)
                    if on_episode is not None:
                        on_episode(task, ep_index, len(frames))
                    ep_index += 1
            finally:
                runs.close()
            for task, counts in per_task.items():
                if counts["episodes"] < episodes:
                    bar.update(episodes - counts["episodes"])
                    _log(f"demo dataset: only {counts['episodes']}/{episodes} successful episodes of {task} "
                         f"in {counts['attempts']} attempts (kept those)")
            if ep_index == 0:
                raise DemoBuildError(f"demo dataset: no scripted episode of {', '.join(tasks)} succeeded within "
                                     f"max_steps={max_steps} ({sum(v['attempts'] for v in per_task.values())} "
                                     f"rollouts); the experts need up to ~150 steps: raise --max-steps")
            ds.finalize()
            ds = None
        with contextlib.suppress(OSError):
            shutil.rmtree(tmp / "images")  # empty after encoding
        seconds = time.perf_counter() - t0
        record = {"params": params, "repo_id": REPO_ID, "fps": FPS, "episodes": ep_index, "frames": num_frames,
                  "per_task": per_task, "build_seconds": round(seconds, 2), "versions": _versions(),
                  "episode_seeds": episode_log}
        (tmp / MARKER).write_text(json.dumps(record, indent=2) + "\n")
        if out.exists():
            _check_replaceable(out, overwrite)  # (or a concurrent build finished first)
        move_into_place(tmp, out)
        return out
    except BaseException:
        if ds is not None:  # stop the writer before deleting its folder (its __del__ would write again)
            with contextlib.suppress(Exception):
                ds.finalize()
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {}
    for pkg in ("wamkit", "lerobot", "metaworld", "mujoco"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "unknown"
    return out


def ensure_demo_dataset(
    root: Path | str | None = None,
    progress: bool = True,
    force: bool = False,
    **params: Any,
) -> Path:
    """The demo dataset for ``params`` (see :func:`build_demo_dataset`), built only when missing.

    ``root`` defaults to :func:`default_demo_root` of the parameters. A complete dataset
    (its marker present) with the same parameters is reused; one with other parameters at
    an explicit ``root`` is an error (``force`` rebuilds it). Any other non-empty folder at
    ``root`` is never touched (``FileExistsError``).
    """
    norm = demo_params(**params)
    out = Path(root).expanduser().absolute() if root is not None else default_demo_root(**params)
    marker = read_marker(out)
    if marker is not None and not force:
        if marker.get("params") != norm:
            raise ValueError(f"demo dataset at {out} was built with other parameters "
                             f"({_describe(marker['params'])}); use another folder or force a rebuild")
        _log(f"demo dataset: reusing {out} ({marker['episodes']} episodes, {marker['frames']} frames)")
        return out
    _check_replaceable(out, overwrite=True)
    _log(f"demo dataset: {'rebuilding' if marker else 'building'} {out} ({_describe(norm)})")
    try:
        build_demo_dataset(out, progress=progress, overwrite=out.exists(), **params)
    except FileExistsError:  # another process finished the same build first
        other = read_marker(out)
        if other is None or other.get("params") != norm:
            raise
    marker = read_marker(out) or {}
    _log(f"demo dataset: wrote {out} ({marker.get('episodes')} episodes, {marker.get('frames')} frames, "
         f"{marker.get('build_seconds')} s)")
    return out


def _describe(p: dict[str, Any]) -> str:
    h, w = p["image_size"]
    return (f"{len(p['tasks'])} tasks × {p['episodes']} episodes, seed {p['seed']}, {h}×{w}, "
            f"cameras {', '.join(p['cameras'])}" + (", depth" if p["depth"] else ""))
