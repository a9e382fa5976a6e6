"""The `wamkit` console script, run as a user would."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

import wamkit
from wamkit.cli import Command, main

WAMKIT = shutil.which("wamkit") or str(Path(sys.executable).with_name("wamkit"))


def run(*args):
    return subprocess.run([WAMKIT, *args], capture_output=True, text=True, timeout=120)


def test_check_ok():
    r = run("check", "--preset", "mt-wam")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("ok: mt-wam")


def test_check_unknown_field_exits_2_with_path_and_allowed():
    r = run("check", "--preset", "mt-wam", "--set", "model.nonexistent=1")
    assert r.returncode == 2
    assert r.stderr.startswith("model.nonexistent: unknown field (allowed: size, dims,")
    assert "Traceback" not in r.stderr


def test_check_wrong_type_exits_2(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("model:\n  mask_policy:\n    type: sideways\n")
    r = run("check", "--preset", "mt-wam", "--config", str(cfg))
    assert r.returncode == 2
    assert r.stderr.strip() == "model.mask_policy.type: unknown mask_policy 'sideways' (allowed: idm, joint, mt-wam, no-future, uncond, uncond-midpoint)"


def test_check_refuses_a_logging_sink_whose_package_is_missing():
    """What training would refuse from the config and the installed packages, `check` refuses
    first: wandb is not in the lock; tensorboard is (a dependency) and passes."""
    import importlib.util

    assert importlib.util.find_spec("wandb") is None and importlib.util.find_spec("tensorboard") is not None
    r = run("check", "--preset", "fast-wam", "--set", "train.wandb=true")
    assert r.returncode == 2
    assert r.stderr.strip() == "train.wandb: needs the wandb package, which is not installed (pip install wandb)"
    assert run("check", "--preset", "fast-wam", "--set", "train.tensorboard=true").returncode == 0


def test_presets_list_and_show():
    r = run("presets", "list")
    assert r.returncode == 0
    names = [line.split()[0] for line in r.stdout.splitlines()[1:]]
    assert {"fast-wam", "mt-wam", "mt-wam-proprio"} <= set(names)
    r = run("presets", "show", "mt-wam", "--set", "model.size=paper", "--set", "model.latent_codec.path=/x",
            "--set", "model.text_encoder.path=/y")
    data = yaml.safe_load(r.stdout)
    assert data["model"]["dims"]["hidden_dim"] == 3072 and data["model"]["mask_policy"]["type"] == "mt-wam"
    assert data["train"]["betas"] == [0.9, 0.95]


def test_plugins_json_lists_builtins_and_entry_points():
    r = run("plugins", "--json")
    rows = {p["name"]: p for p in json.loads(r.stdout)}
    assert rows["wamkit.components.masks"]["builtin"] is True
    assert rows["wamkit.components.masks"]["components"]["mask_policy"] == ["idm", "joint", "mt-wam", "no-future", "uncond"]
    assert rows["testplugin"]["components"]["target"] == ["future-proprio"]
    assert rows["testplugin"]["hooks"] == ["register_attention_backends", "register_commands", "register_inference_modes",
                                           "register_mask_patterns", "register_mask_policies", "register_presets",
                                           "register_simulators", "register_targets"]


def test_plugins_all_shows_plugins_kept_out_by_allowlist():
    import os

    env = {**os.environ, "WAMKIT_LOAD_PLUGINS": ""}
    r = subprocess.run([WAMKIT, "plugins", "--all", "--json"], capture_output=True, text=True, env=env)
    rows = {p["name"]: p for p in json.loads(r.stdout)}
    assert rows["testplugin"]["loaded"] is False


def test_masks_show_text_and_png(tmp_path):
    png = tmp_path / "mask.png"
    r = run("masks", "show", "--preset", "mt-wam", "--png", str(png))
    assert r.returncode == 0, r.stderr
    assert "ref_branch" in r.stdout and "ref_action" in r.stdout
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_masks_show_inference_drops_future_video():
    r = run("masks", "show", "--preset", "fast-wam", "--inference")
    assert "video[" not in r.stdout and "ref[" in r.stdout


def test_info():
    r = run("info")
    assert r.returncode == 0 and "wamkit 0.1.0" in r.stdout and "torch device:" in r.stdout


def test_third_party_preset_validates():
    r = run("check", "--preset", "mt-wam-proprio")
    assert r.returncode == 0, r.stderr
    assert "proprio (future-proprio" in r.stdout


def test_plugin_adds_a_verb(temp_plugin, capsys):
    class VerbPlugin:
        @staticmethod
        @wamkit.hookimpl
        def register_commands(register):
            register(Command("hello", "say hello", lambda p: p.add_argument("who"),
                             lambda a: print(f"hello {a.who}") or 0))

    temp_plugin(VerbPlugin)
    assert main(["hello", "world"]) == 0
    assert capsys.readouterr().out == "hello world\n"


def test_unknown_verb_exits_2():
    r = run("frobnicate")
    assert r.returncode == 2 and "invalid choice" in r.stderr
