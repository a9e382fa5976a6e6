"""Damaged inputs the run depends on — dataset parts, episode videos, checkpoint files, teacher
weights, a full disk — each end in one line that names the file (and the episode), never a
traceback, and nothing already written is lost."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from model_helpers import run_overlay

from wamkit.cli import main
from wamkit.testing.datasets import write_tiny_dataset


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny", episodes=2, frames=12)


@pytest.fixture
def data(tmp_path, pristine):
    return Path(shutil.copytree(pristine, tmp_path / "tiny"))


def _train(capsys, tmp_path, data, *extra):
    code = main(["train", "--preset", "fast-wam", "--config", str(run_overlay(tmp_path, data)), *extra])
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err.strip().splitlines()[-1]


def _where(data):
    return f"wamkit train: dataset 'test/tiny' at {data}: "


def test_a_missing_tasks_table_is_named_not_a_hub_lookup(tmp_path, capsys, data):
    (data / "meta" / "tasks.parquet").unlink()
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=a")
    assert code == 2 and line.startswith(_where(data) + "meta/tasks.parquet is missing")
    assert [p.name for p in (tmp_path / "runs" / "a").iterdir()] == [".lock"]  # nothing of a run written


def test_features_that_disagree_with_the_data_files_are_named(tmp_path, capsys, data):
    info = json.loads((data / "meta" / "info.json").read_text())
    info["features"]["action"]["shape"] = [7]
    (data / "meta" / "info.json").write_text(json.dumps(info))
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=b")
    assert code == 2 and line == (_where(data) + "feature 'action' is declared with shape (7,) in meta/info.json, "
                                  "but data/chunk-000/file-000.parquet holds 4 value(s) per row")
    info["features"]["observation.velocity"] = {"dtype": "float32", "shape": [2], "names": None}
    info["features"]["action"]["shape"] = [4]
    (data / "meta" / "info.json").write_text(json.dumps(info))
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=b")
    assert code == 2 and line.startswith(_where(data) + "meta/info.json declares feature 'observation.velocity', "
                                         "which data/chunk-000/file-000.parquet lacks (its columns: ")


@pytest.mark.parametrize("edit, says", [
    (lambda i: i.update(fps=30), "meta/info.json declares fps 30, but videos/observation.images.corner/chunk-000/"
                                 "file-000.mp4 plays at 20 fps"),
    (lambda i: i["features"]["observation.images.corner"]["info"].update({"video.height": 64, "video.width": 64}),
     "meta/info.json declares feature 'observation.images.corner' as 64x64 frames, but videos/"
     "observation.images.corner/chunk-000/file-000.mp4 holds 32x32 frames"),
    (lambda i: i["features"]["observation.images.corner"].update(shape=[64, 64, 3]),
     "meta/info.json declares feature 'observation.images.corner' as 64x64 frames (shape [64, 64, 3]), but videos/"
     "observation.images.corner/chunk-000/file-000.mp4 holds 32x32 frames"),
    (lambda i: i["features"]["observation.images.corner"]["info"].update({"video.fps": 30}),
     "meta/info.json declares feature 'observation.images.corner' with video.fps 30, but videos/"
     "observation.images.corner/chunk-000/file-000.mp4 plays at 20 fps"),
    (lambda i: i["features"]["observation.state"].update(dtype="int64"),
     "feature 'observation.state' is declared as int64 in meta/info.json, but data/chunk-000/file-000.parquet holds "
     "float values"),
    (lambda i: i.update(total_frames=3 * i["total_frames"]),
     "meta/info.json declares total_frames 72, but the data/ parquet files hold 24 rows"),
], ids=["fps", "frame-size", "frame-shape", "video-fps", "dtype", "total-frames"])
def test_metadata_that_disagrees_with_the_files_is_named(tmp_path, capsys, data, edit, says):
    info = json.loads((data / "meta" / "info.json").read_text())
    edit(info)
    (data / "meta" / "info.json").write_text(json.dumps(info))
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=m")
    assert code == 2 and line == _where(data) + says


def test_a_missing_episode_video_and_an_old_format_are_named(tmp_path, capsys, data):
    shutil.rmtree(data / "videos" / "observation.images.gripper")
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=c")
    assert code == 2 and line == (_where(data) + "feature 'observation.images.gripper' is a video, but "
                                  "videos/observation.images.gripper/ holds no .mp4 file")
    info = json.loads((data / "meta" / "info.json").read_text())
    (data / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=c")
    assert code == 2 and line.startswith(_where(data) + "written in LeRobot format v2.1; lerobot reads v3.0 "
                                         "(convert it: `python -m lerobot.scripts.convert_dataset_v21_to_v30")


@pytest.mark.parametrize("frame_cache", ["auto", "never"])
def test_a_corrupt_episode_video_names_the_episode_and_its_files(tmp_path, capsys, data, frame_cache):
    video = data / "videos" / "observation.images.corner" / "chunk-000" / "file-000.mp4"
    video.write_bytes(os.urandom(video.stat().st_size))
    code, line = _train(capsys, tmp_path, data, "--set", "train.name=d", "--set", f"data.frame_cache={frame_cache}")
    assert code == 2
    assert line.startswith(_where(data) + "episode ") and " cannot be read (" in line
    assert "videos/observation.images.corner/chunk-000/file-000.mp4" in line
    assert "observation.images.gripper" not in line  # only the broken camera's video is named
    assert not (tmp_path / "runs" / "d" / "checkpoints").exists()


def test_an_error_a_loader_worker_re_raised_is_reported_as_its_own_line():
    from torch._utils import ExceptionWrapper

    from wamkit.cli import _message
    from wamkit.runtime.data.windows import DatasetError

    try:
        try:
            raise DatasetError("dataset 'x' at /d: episode 3 frame 5 (videos v.mp4) cannot be read (RuntimeError: eof)")
        except DatasetError:
            ExceptionWrapper(where="in DataLoader worker process 0").reraise()  # what the DataLoader does
    except DatasetError as exc:
        assert "Original Traceback" in str(exc)
        assert _message(exc) == ("dataset 'x' at /d: episode 3 frame 5 (videos v.mp4) cannot be read "
                                 "(RuntimeError: eof) (in a data-loader worker)")


@pytest.fixture(scope="module")
def stopped(tmp_path_factory, pristine):
    """A run stopped after its checkpoint of step 3 (of 6), trained once for the module."""
    tmp = tmp_path_factory.mktemp("stopped")
    overlay = run_overlay(tmp, pristine)
    assert main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=r",
                 "--stop-after", "3"]) == 0
    return tmp / "runs" / "r"


@pytest.fixture
def stopped_run(tmp_path, stopped, capsys):
    capsys.readouterr()
    return Path(shutil.copytree(stopped, tmp_path / "r", ignore=shutil.ignore_patterns(".lock")))


def test_a_truncated_optimizer_state_is_named_before_anything_is_built(stopped_run, capsys):
    ck = stopped_run / "checkpoints" / "0000003"
    data = (ck / "optimizer.safetensors").read_bytes()
    (ck / "optimizer.safetensors").write_bytes(data[: len(data) // 2])
    code = main(["train", "--resume", str(stopped_run)])
    err = capsys.readouterr().err.strip().splitlines()[-1:]  # after the run's own info lines
    assert code == 2 and err == [f"wamkit train: {ck}/optimizer.safetensors: its content differs from the sha256 "
                                 f"checksums.json recorded when it was written (damaged or replaced since); "
                                 f"the run has no earlier checkpoint"]
    assert (ck / "model.safetensors").is_file() and (stopped_run / "last").read_text().strip() == "0000003"


def _no_bigger_than(limit: int):
    def cap():  # the child writes past `limit` bytes → EFBIG, as a full disk gives ENOSPC
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return cap


def test_a_checkpoint_the_disk_refuses_is_one_line_and_the_last_one_stays(stopped_run):
    before = {p.name: p.read_bytes() for p in (stopped_run / "checkpoints" / "0000003").iterdir()}
    assert max(len(b) for b in before.values()) > 500_000  # the weights files exceed the cap below
    proc = subprocess.run([sys.executable, "-m", "wamkit", "train", "--resume", str(stopped_run)],
                          capture_output=True, text=True, env={**os.environ, "HF_HUB_OFFLINE": "1"},
                          preexec_fn=_no_bigger_than(500_000), timeout=600)
    assert "Traceback" not in proc.stderr
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines()[-1] == (
        f"wamkit train: checkpoint of step 6 could not be written in {stopped_run}/checkpoints (File too large: "
        f"{stopped_run}/checkpoints/.tmp-0000006/model.safetensors); last good checkpoint: "
        f"{stopped_run}/checkpoints/0000003")
    assert sorted(p.name for p in (stopped_run / "checkpoints").iterdir()) == ["0000003"]  # no partial folder
    assert (stopped_run / "last").read_text().strip() == "0000003"
    assert {p.name: p.read_bytes() for p in (stopped_run / "checkpoints" / "0000003").iterdir()} == before


def test_a_run_folder_that_cannot_be_made_is_one_line(tmp_path, capsys, data):
    (tmp_path / "afile").write_text("not a folder")
    code, line = _train(capsys, tmp_path, data, "--set", f"train.run_dir={tmp_path}/afile/runs")
    assert code == 1 and line == (f"wamkit train: Not a directory: {tmp_path}/afile/runs/fast-wam "
                                  f"(wamkit --debug train ... shows the traceback)")


@pytest.mark.parametrize("damage", ["truncated", "pickled object"])
def test_damaged_teacher_weights_are_named_and_never_unpickled(tmp_path, damage):
    from wamkit.core.weights import CheckpointError, read_torch_weights

    path = tmp_path / "w.pth"
    if damage == "truncated":
        torch.save({"a": torch.ones(8)}, path)
        path.write_bytes(path.read_bytes()[:100])
        want = f"{path}: damaged or not a torch weights file (RuntimeError: PytorchStreamReader failed"
    else:
        torch.save({"a": Path("/")}, path)  # any object torch's safe loader refuses
        want = f"{path}: holds objects other than tensors, which wamkit does not unpickle"
    with pytest.raises(CheckpointError) as exc:
        read_torch_weights(path)
    assert str(exc.value).startswith(want) and "weights_only=False" not in str(exc.value)
