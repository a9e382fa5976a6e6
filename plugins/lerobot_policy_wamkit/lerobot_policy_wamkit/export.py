"""``wamkit export``: a wamkit run or checkpoint → a lerobot pretrained-policy folder.

The folder holds lerobot's files — ``config.json`` (type ``wamkit``), ``model.safetensors``,
``policy_preprocessor.json`` / ``policy_postprocessor.json`` and their steps' state
(``*.safetensors``: the normalisation statistics) — and the checkpoint's own files beside them
(``config.yaml``, ``normalization.json``, ``trainer.json``, ``codec.safetensors`` where the run
fitted a codec; the optimizer state is left out), so it is a self-contained wamkit checkpoint
too. It is written into a temporary folder and renamed into place: a failed export leaves
nothing behind.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_policy_wamkit.configuration_wamkit import WamkitConfig
from lerobot_policy_wamkit.processor_wamkit import make_wamkit_pre_post_processors

SKIP = {"optimizer.safetensors"}


def export(checkpoint: str | Path, out: str | Path, *, n_action_steps: int | None = None, denoise_steps: int = 10,
           device: str = "cpu", overwrite: bool = False) -> Path:
    """Write the lerobot pretrained folder of ``checkpoint`` (a run directory → its newest
    checkpoint, or one checkpoint folder) to ``out``; returns ``out``.

    ``n_action_steps``: actions executed per chunk (default: the run's re-plan interval, half
    the action horizon); ``denoise_steps``: Euler steps of the action expert."""
    from wamkit.runtime.eval.policy import WamPolicy

    out = Path(out).absolute()
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"{out} exists and is not empty (pass --overwrite to replace it)")
    wam = WamPolicy(checkpoint, device=device, replan=n_action_steps, denoise_steps=denoise_steps)
    ckpt = wam.checkpoint
    data = wam.config.data
    state_dim = wam.normalizer.dim(data.state_key)
    action_dim = wam.normalizer.dim(data.action_key)
    inputs = {f"{OBS_IMAGES}.{c}": PolicyFeature(FeatureType.VISUAL, (3, *wam.image_size)) for c in wam.cameras}
    inputs[OBS_STATE] = PolicyFeature(FeatureType.STATE, (state_dim,))
    config = WamkitConfig(chunk_size=wam.horizon, n_action_steps=wam.replan, denoise_steps=denoise_steps,
                          run_name=wam.name, device=device, input_features=inputs,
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
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
