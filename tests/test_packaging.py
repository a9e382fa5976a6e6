"""The package as a user installs it: a wheel built from this checkout carries the presets and
works on its own (no checkout on the path), and a mask policy that extends a built-in's rules
drops in through the public API and trains."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Literal

import pytest
from model_helpers import run_overlay
from pydantic import Field

from wamkit.testing.datasets import write_tiny_dataset

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel_install(tmp_path_factory):
    """The wheel of this checkout installed (without dependencies) into a folder of its own."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"  # a copy of what the build reads, so no build/ folder lands in the checkout
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "wamkit", src / "wamkit", symlinks=True, ignore=ignore)
    shutil.copytree(ROOT / "presets", src / "presets", ignore=ignore)
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, src / f)
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(tmp),
                    str(src)], check=True, capture_output=True)
    (whl,) = tmp.glob("wamkit-*.whl")
    target = tmp / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(whl)],
                   check=True, capture_output=True)
    return whl, target


def _run(target: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target), "HF_HUB_OFFLINE": "1"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_the_wheel_ships_the_presets_and_works_without_the_checkout(wheel_install, tmp_path):
    whl, target = wheel_install
    import zipfile

    names = zipfile.ZipFile(whl).namelist()
    shipped = {Path(n).name for n in names if n.startswith("wamkit/presets/")}
    assert {f.name for f in (ROOT / "presets").glob("*.yaml")} == shipped
    assert not any(n.startswith(("tests/", "presets/", "benchmarks/")) for n in names)

    where = _run(target, tmp_path, "-c", "import json, wamkit, wamkit.components.presets as p; "
                 "print(json.dumps([wamkit.__file__, str(p.PRESET_DIR), wamkit.__version__]))")
    assert where.returncode == 0, where.stderr
    pkg, presets, version = json.loads(where.stdout)
    assert Path(pkg).is_relative_to(target) and Path(presets).is_relative_to(target)  # not the checkout
    assert not Path(presets).is_symlink() and version == "0.1.0"

    listed = _run(target, tmp_path, "-m", "wamkit", "presets", "list")
    assert listed.returncode == 0, listed.stderr
    assert {"fast-wam", "mt-wam", "video-pretrain"} <= {ln.split()[0] for ln in listed.stdout.splitlines()[1:]}
    check = _run(target, tmp_path, "-m", "wamkit", "check", "--preset", "mt-wam")
    assert check.returncode == 0 and check.stdout.startswith("ok: mt-wam"), check.stdout + check.stderr


def test_a_tiny_train_runs_from_the_wheel(wheel_install, tmp_path):
    _, target = wheel_install
    data = write_tiny_dataset(tmp_path / "tiny", episodes=2, frames=12)
    overlay = run_overlay(tmp_path, data, steps=2, batch_size=2, save_every=2, log_every=1)
    out = _run(target, tmp_path, "-m", "wamkit", "train", "--preset", "fast-wam", "--config", str(overlay),
               "--set", "train.name=wheel")
    assert out.returncode == 0, out.stderr[-2000:]
    run = tmp_path / "runs" / "wheel"
    assert (run / "last").read_text().strip() and len((run / "metrics.jsonl").read_text().splitlines()) == 2


def test_a_mask_policy_extending_a_builtin_trains(tmp_path, temp_plugin):
    """A third-party policy that subclasses the built-in Fast-WAM mask and adds a rule, written
    against wamkit.api only: registered, checked, its rule in the mask, two training steps."""
    from wamkit.api import RulesConfig, UncondMask, hookimpl, plan
    from wamkit.core.config.presets import resolve
    from wamkit.runtime.train.trainer import Trainer

    class SeeFutureMask(UncondMask):
        """Fast-WAM whose actions also read the (noisy) future video."""

        name = "uncond-sees-future"
        rules = UncondMask.rules + ("action -> video",)

        class Config(RulesConfig):
            type: Literal["uncond-sees-future"] = Field(default="uncond-sees-future", description="test policy")

        def inference(self) -> str:
            return "joint"

    class Plugin:
        @staticmethod
        @hookimpl
        def register_mask_policies(register):
            register(SeeFutureMask)

    temp_plugin(Plugin)
    data = write_tiny_dataset(tmp_path / "tiny", episodes=2, frames=12)
    overlay = run_overlay(tmp_path, data, {"mask_policy": {"type": "uncond-sees-future"}}, steps=2, batch_size=2,
                          save_every=2, log_every=1)
    cfg = resolve("fast-wam", [overlay])
    asm = plan(cfg, encoders=False)
    mask, lay = asm.mask(), asm.layout
    assert mask[lay.span("action"), lay.span("video")].all()      # the added rule
    base = plan(resolve("fast-wam", [run_overlay(tmp_path, data)]), encoders=False)
    assert not base.mask()[base.layout.span("action"), base.layout.span("video")].any()
    Trainer(cfg, tmp_path / "runs" / "mask", log=lambda m: None).train()
    assert (tmp_path / "runs" / "mask" / "last").is_file()
