"""A run's config read back: ``config.yaml`` of a run or checkpoint folder, validated against the
registry that is loaded now (the plan's ``model.init_from``, training, evaluation)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from wamkit.core.config.presets import ConfigError, validate


def read_run_config(run: Path) -> Any:
    """The validated config a run was started with."""
    path = run / "config.yaml"
    if not path.is_file():
        raise ConfigError([f"{run}: not a run directory (config.yaml missing)"])
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        where = getattr(exc, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise ConfigError([f"{path}: unreadable{at} ({type(exc).__name__}: {str(exc).splitlines()[0]})"]) from None
    if not isinstance(data, dict) or "config" not in data:
        raise ConfigError([f"{path}: no `config` section"])
    cfg = data["config"]
    lc = (cfg.get("model") or {}).get("latent_codec") if isinstance(cfg, dict) else None
    if isinstance(lc, dict) and isinstance(lc.get("weights"), str) and not Path(lc["weights"]).is_absolute():
        lc["weights"] = str(Path(run).resolve() / lc["weights"])  # relative to the run folder
    data = cfg.get("data") if isinstance(cfg, dict) else None
    if isinstance(data, dict) and "resize" not in data:
        data["resize"] = "stretch"  # a run from before data.resize: its cameras were stretched
    return validate(cfg)
