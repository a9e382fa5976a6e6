"""``wamkit export``: a wamkit run or checkpoint → a lerobot pretrained-policy folder.

The folder holds lerobot's files — ``config.json`` (type ``wamkit``), ``model.safetensors``,
``policy_preprocessor.json`` / ``policy_postprocessor.json`` and their steps' state
(``*.safetensors``: the normalisation statistics) — and the checkpoint's own files beside them
(``config.yaml``, ``normalization.json``, ``trainer.json``, ``codec.safetensors`` where the run
fitted a codec; the optimizer state is left out), so it is a self-contained wamkit checkpoint
too. It is written into a temporary folder and renamed into place: a failed export leaves
nothing behind. ``overwrite`` replaces only a previous export (a folder whose ``config.json``
is of type ``wamkit``), never a run or any other folder; the old one steps aside until the new
one is in place.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from wamkit.interop import native_camera_sizes

from lerobot_policy_wamkit.configuration_wamkit import WamkitConfig
from lerobot_policy_wamkit.processor_wamkit import make_wamkit_pre_post_processors

SKIP = {"optimizer.safetensors"}


def export(checkpoint: str | Path, out: str | Path, *, n_action_steps: int | None = None, denoise_steps: int = 10,
           device: str = "cpu", overwrite: bool = False,
           cameras: dict[str, tuple[int, int]] | tuple[int, int] | None = None,
           rename: dict[str, str] | None = None) -> Path:
    """Write the lerobot pretrained folder of ``checkpoint`` (a run directory → its newest
    checkpoint, or one checkpoint folder) to ``out``; returns ``out``.

    ``n_action_steps``: actions executed per chunk (default: the run's re-plan interval, half
    the action horizon); ``denoise_steps``: Euler steps of the action expert; ``device``: where
    lerobot loads it; ``cameras``: the ``(height, width)`` each camera delivers (one pair: every camera), declared as the
    policy's image features — lerobot's policy server resizes raw images to them, then the policy
    fits them to the run's size as training did (default:
    :func:`wamkit.core.datasets.native_camera_sizes`); ``rename``: camera → the batch key it arrives
    under when that is not ``observation.images.<camera>`` (lerobot's ``pusht`` env calls its one
    camera ``observation.image``), so lerobot tools need no ``--rename_map``."""
    from wamkit.interop import WamPolicy

    out = Path(out).absolute()
    _clean_stale(out)
    replace = _check_out(out, overwrite)
    wam = WamPolicy(checkpoint, device=device, replan=n_action_steps, denoise_steps=denoise_steps)
    for held in (wam.run, wam.checkpoint):
        if held.resolve().is_relative_to(out.resolve()):
            raise FileExistsError(f"{out} holds the checkpoint being exported ({held}); choose another --out")
    ckpt = wam.checkpoint
    data = wam.config.data
    state_dim = wam.normalizer.dim(data.state_key)
    action_dim = wam.normalizer.dim(data.action_key)
    if isinstance(cameras, tuple):
        cameras = {c: cameras for c in wam.cameras}
    sizes = {**native_camera_sizes(wam.config.data), **(cameras or {})}
    keys = camera_keys(wam.cameras, rename or {})
    inputs = {keys.get(c, f"{OBS_IMAGES}.{c}"): PolicyFeature(FeatureType.VISUAL, (3, *sizes[c])) for c in wam.cameras}
    inputs[OBS_STATE] = PolicyFeature(FeatureType.STATE, (state_dim,))
    config = WamkitConfig(chunk_size=wam.horizon, n_action_steps=wam.replan, denoise_steps=denoise_steps,
                          run_name=wam.name, device=device, input_features=inputs, camera_keys=keys,
                          output_features={ACTION: PolicyFeature(FeatureType.ACTION, (action_dim,))})
    pre, post = make_wamkit_pre_post_processors(config, normalizer=wam.normalizer, state_key=data.state_key,
                                                action_key=data.action_key)

    tmp = out.parent / f".{out.name}.export-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        names = {p.name for p in ckpt.iterdir() if p.is_file()} - SKIP
        if "config.yaml" not in names:  # a checkpoint inside a run reads the run's config and codec
            for extra in ("config.yaml", "codec.safetensors"):
                if (wam.run / extra).is_file():
                    shutil.copy2(wam.run / extra, tmp / extra)
        for name in sorted(names):
            shutil.copy2(ckpt / name, tmp / name)
        config._save_pretrained(tmp)
        pre.save_pretrained(tmp)
        post.save_pretrained(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = out.parent / f".{out.name}.replaced-{os.getpid()}"
    if replace:  # the previous export steps aside until the new one is in place
        out.rename(old)
    elif out.exists():
        out.rmdir()  # an empty folder
    tmp.rename(out)
    shutil.rmtree(old, ignore_errors=True)
    return out


def camera_keys(cameras: list[str], rename: dict[str, str]) -> dict[str, str]:
    """``rename`` checked against the run's ``cameras``: each a camera of the run, each key a lerobot
    image key (``observation.image`` or ``observation.images.<name>``) that no other camera has;
    the renames that change a key (``PolicyError`` otherwise)."""
    from wamkit.interop import PolicyError

    out: dict[str, str] = {}
    for cam, key in rename.items():
        if cam not in cameras:
            raise PolicyError(f"--rename {cam}={key}: the run has no camera {cam!r} (its cameras: {', '.join(cameras)})")
        if not (key == "observation.image" or (key.startswith(f"{OBS_IMAGES}.") and len(key) > len(OBS_IMAGES) + 1)):
            raise PolicyError(f"--rename {cam}={key}: not a lerobot image key (allowed: observation.image or "
                              f"{OBS_IMAGES}.<name>)")
        if key != f"{OBS_IMAGES}.{cam}":
            out[cam] = key
    final = {c: out.get(c, f"{OBS_IMAGES}.{c}") for c in cameras}
    for key in dict.fromkeys(final.values()):
        holders = [c for c, k in final.items() if k == key]
        if len(holders) > 1:
            raise PolicyError(f"--rename: key {key} would carry cameras {', '.join(holders)}; each needs its own key")
    return out


def _clean_stale(out: Path) -> None:
    """What an export killed before it finished left beside ``out``: its temp folder is removed, and
    a previous export it had stepped aside is put back where no new one took its place."""
    import re

    import psutil

    if not out.parent.is_dir():
        return
    for p in out.parent.iterdir():
        m = re.fullmatch(rf"\.{re.escape(out.name)}\.(export|replaced)-(\d+)", p.name)
        if not m or psutil.pid_exists(int(m.group(2))):
            continue
        if m.group(1) == "replaced" and not out.exists():
            p.rename(out)
        else:
            shutil.rmtree(p, ignore_errors=True)


def _is_export(folder: Path) -> bool:
    try:
        return json.loads((folder / "config.json").read_text()).get("type") == "wamkit"
    except (OSError, ValueError, AttributeError):
        return False


def _check_out(out: Path, overwrite: bool) -> bool:
    """Whether ``out`` holds a previous export to replace; ``FileExistsError`` for anything else
    that is there (a file, a link, a folder that is not a wamkit export)."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise FileExistsError(f"{out} exists and is not a folder")
    if not out.exists() or not any(out.iterdir()):
        return False
    if not overwrite:
        raise FileExistsError(f"{out} exists and is not empty (pass --overwrite to replace a previous export)")
    if not _is_export(out):
        raise FileExistsError(f"{out} is not a wamkit export (no config.json of type 'wamkit'); --overwrite replaces "
                              f"only a previous export")
    return True
