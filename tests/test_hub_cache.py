"""Datasets named by repo id alone (issue 31): found where lerobot keeps them — its home folder, its
revision-safe Hub cache, the HF hub cache — without a network call, and trained on; a dataset in none
of them is one line naming where it was looked for."""

from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

import pytest
import yaml
from model_helpers import run_overlay

from wamkit.cli import main
from wamkit.core.config.presets import resolve
from wamkit.core.errors import ConfigError
from wamkit.testing.datasets import write_tiny_dataset


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny", episodes=2, frames=12)


def _as_hub_snapshot(dataset: Path, cache: Path, repo_id: str, ref: str = "v3.0") -> Path:
    """``dataset`` laid out as huggingface_hub caches a repo: blobs, a snapshot of links, a ref."""
    repo = cache / ("datasets--" + repo_id.replace("/", "--"))
    snap = repo / "snapshots" / "0123abcd"
    for f in sorted(p for p in dataset.rglob("*") if p.is_file()):
        blob = repo / "blobs" / hashlib.sha256(f.read_bytes()).hexdigest()
        blob.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(f, blob)
        link = snap / f.relative_to(dataset)
        link.parent.mkdir(parents=True, exist_ok=True)
        link.symlink_to(os.path.relpath(blob, link.parent))
    (repo / "refs").mkdir(parents=True, exist_ok=True)
    (repo / "refs" / ref).write_text("0123abcd")
    return snap


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return tmp_path


def test_a_repo_id_in_lerobots_hub_cache_trains_offline(home, pristine, capsys):
    snap = _as_hub_snapshot(pristine, home / "lerobot" / "hub", "test/tiny")
    cfg = resolve("fast-wam", sets=["data.datasets=[{repo_id: test/tiny}]"])
    assert cfg.data.datasets[0].root == str(snap)
    overlay = run_overlay(home, pristine)
    data = yaml.safe_load(overlay.read_text())
    data["data"]["datasets"] = [{"repo_id": "test/tiny"}]
    data["train"].update(steps=2, save_every=2)
    overlay.write_text(yaml.safe_dump(data))
    assert main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=hub"]) == 0
    recorded = yaml.safe_load((home / "runs" / "hub" / "config.yaml").read_text())["config"]["data"]["datasets"]
    assert recorded == [{"root": str(snap), "repo_id": "test/tiny"}]  # the run says which folder it read


def test_data_inspect_takes_a_repo_id_and_its_overlay_names_it(home, pristine, capsys):
    snap = _as_hub_snapshot(pristine, home / "hub", "test/tiny", ref="main")  # `hf download`'s cache
    out = home / "overlay.yaml"
    assert main(["data", "inspect", "test/tiny", "--write", str(out)]) == 0
    assert capsys.readouterr().out.startswith(f"{snap}  (LeRobot v3.0, 20 fps, 2 episodes, 24 frames)")
    assert yaml.safe_load(out.read_text())["data"]["datasets"] == [{"repo_id": "test/tiny"}]


def test_a_local_copy_under_lerobot_home_comes_first(home, pristine):
    _as_hub_snapshot(pristine, home / "hub", "test/tiny")
    local = Path(shutil.copytree(pristine, home / "lerobot" / "test" / "tiny"))
    assert resolve("fast-wam", sets=["data.datasets=[{repo_id: test/tiny}]"]).data.datasets[0].root == str(local)


def test_a_repo_id_in_no_cache_names_where_it_was_looked_for(home, capsys):
    with pytest.raises(ConfigError) as exc:
        resolve("fast-wam", sets=["data.datasets=[{repo_id: lerobot/pusht}]"])
    assert exc.value.lines == [
        f"data.datasets.0: no root given, and 'lerobot/pusht' is in none of lerobot's caches (looked in "
        f"{home}/lerobot/lerobot/pusht, {home}/lerobot/hub/datasets--lerobot--pusht, {home}/hub/datasets--lerobot--pusht)"
        f"; fetch it once where the Hub is reachable (`hf download lerobot/pusht --repo-type dataset`) or set root to "
        f"its folder"]
    assert main(["data", "inspect", "lerobot/pusht"]) == 2
    assert capsys.readouterr().err.strip() == (
        f"wamkit data inspect: no folder lerobot/pusht, and no dataset 'lerobot/pusht' in lerobot's caches (looked in "
        f"{home}/lerobot/lerobot/pusht, {home}/lerobot/hub/datasets--lerobot--pusht, {home}/hub/datasets--lerobot--pusht)")


def test_the_documented_hub_commands_run_offline(home, tmp_path, monkeypatch, capsys):
    """docs/lerobot.md's repo-id example: `hf download` stands here for the dataset placed in the HF
    hub cache the way it leaves one; then inspect and train with nothing but the repo id."""
    import shlex

    from test_doc_commands import worked_example

    commands = worked_example("docs/lerobot.md", "tests/test_hub_cache.py")
    assert [shlex.split(c)[:2] for c in commands] == [["hf", "download"], ["HF_HUB_OFFLINE=1", "wamkit"],
                                                       ["HF_HUB_OFFLINE=1", "wamkit"]]
    pusht_like = write_tiny_dataset(tmp_path / "src", episodes=2, frames=12, cameras=("top",), size=(96, 96),
                                    fps=10, action_dim=2, state_dim=2, repo_id="lerobot/pusht")
    _as_hub_snapshot(pusht_like, home / "hub", "lerobot/pusht", ref="main")
    monkeypatch.chdir(tmp_path)
    short = ["--set", "train.steps=2", "--set", "model.size=tiny", "--set", "model.dims.text_dim=384",
             "--set", "train.batch_size=2", "--set", "train.num_workers=0", "--set", "train.save_every=2",
             "--set", f"train.run_dir={tmp_path / 'runs'}"]
    for cmd in commands[1:]:
        argv = shlex.split(cmd)[2:]
        assert main(argv + (short if argv[0] == "train" else [])) == 0, cmd
    assert (tmp_path / "runs" / "fast-wam" / "last").is_file()
