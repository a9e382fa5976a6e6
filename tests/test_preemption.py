"""Preemption and process hygiene: a group SIGTERM saves and exits 4 and the resumed run equals
the uninterrupted one bit for bit, a SIGKILLed trainer leaves no worker behind; one writer per run
or results folder; resume refuses an edited config."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from model_helpers import run_overlay
from proc_helpers import descendants, gone_within

from wamkit.runtime.locks import FolderLock
from wamkit.testing.datasets import write_tiny_dataset

ENV = {**os.environ, "HF_HUB_OFFLINE": "1"}


def start(args, log, env=ENV):
    return subprocess.Popen([sys.executable, "-m", "wamkit", "train", *args], env=env, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def wait_for_file(proc, path: Path, timeout: float = 300) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            return
        assert proc.poll() is None, f"training exited early ({proc.returncode})"
        time.sleep(0.05)
    raise AssertionError(f"no {path.name} within {timeout} s")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny", episodes=2, frames=12)


def test_sigterm_saves_and_resume_is_exact_and_no_process_is_left(tmp_path, tiny_data):
    from safetensors.torch import load_file

    overlay = run_overlay(tmp_path, tiny_data, steps=12, batch_size=2, save_every=5, log_every=4, num_workers=1)
    runs = tmp_path / "runs"
    log = open(tmp_path / "log.txt", "ab")
    from wamkit.cli import main

    # the uninterrupted reference, in this process and without workers (the data order does not
    # depend on them)
    assert main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=full",
                 "--set", "train.num_workers=0"]) == 0

    cut, paused = runs / "cut", tmp_path / "paused"
    # the trainer waits after step 3 for the signal (wamkit.runtime.procs.pause_point): no race
    env = {**ENV, "WAMKIT_PAUSE_AFTER_STEP": "3", "WAMKIT_PAUSE_FILE": str(paused)}
    p = start(["--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=cut"], log, env)
    wait_for_file(p, paused)
    helpers = descendants(p.pid)
    assert helpers, "a loader worker should be running"
    os.killpg(p.pid, signal.SIGTERM)  # as a scheduler does: the whole group, workers included
    assert p.wait(timeout=300) == 4
    text = (tmp_path / "log.txt").read_text()
    assert "wamkit train: stopped by SIGTERM after step" in text and "--resume" in text
    assert gone_within(helpers, 10) == set(), "workers outlived a SIGTERM'd trainer"
    stopped = int(text.split("stopped by SIGTERM after step ")[1].split(";")[0])
    assert stopped == 3 and (cut / "checkpoints" / f"{stopped:07d}").is_dir()

    # how a run executes may change on resume (here: no loader workers), what it computes may not
    import yaml

    data = yaml.safe_load((cut / "config.yaml").read_text())
    data["config"]["train"]["num_workers"] = 0
    (cut / "config.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["train", "--resume", str(cut)]) == 0
    a = load_file(str(runs / "full" / "checkpoints" / "0000012" / "model.safetensors"))
    b = load_file(str(cut / "checkpoints" / "0000012" / "model.safetensors"))
    assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a), "resume after preemption is not exact"


LOADER = """
import sys, time
import torch
from types import SimpleNamespace
from wamkit.runtime.train.pipeline import make_loader

class Slow(torch.utils.data.Dataset):
    def __len__(self):
        return 64
    def __getitem__(self, i):
        time.sleep(0.5)
        return {"x": torch.zeros(1)}

if __name__ == "__main__":
    t = SimpleNamespace(batch_size=1, seed=0, num_workers=2)
    it = iter(make_loader(Slow(), t, 0, 64))
    next(it)
    print("ready", flush=True)
    time.sleep(600)
"""


def test_loader_workers_die_with_a_sigkilled_trainer(tmp_path):
    """The training loader's workers (children of a forkserver, not of the trainer) watch the
    trainer's pid: a trainer killed outright leaves none behind."""
    script = tmp_path / "loader.py"
    script.write_text(LOADER)
    p = subprocess.Popen([sys.executable, str(script)], env=ENV, stdout=subprocess.PIPE, text=True,
                         start_new_session=True)
    assert p.stdout.readline().strip() == "ready"
    helpers = descendants(p.pid)
    assert len(helpers) >= 3  # forkserver (+ its resource tracker) and two workers
    os.kill(p.pid, signal.SIGKILL)
    p.wait(timeout=60)
    assert gone_within(helpers, 10) == set(), "loader workers outlived a SIGKILLed trainer"


def test_a_second_writer_is_refused_with_one_line(tmp_path, tiny_data, capsys):
    from wamkit.cli import main

    overlay = run_overlay(tmp_path, tiny_data, steps=2, batch_size=2)
    run = tmp_path / "runs" / "busy"
    with FolderLock(run, "another wamkit train"):
        code = main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=busy"])
    err = capsys.readouterr().err
    assert code == 2
    assert f"wamkit train: {run} is in use by process {os.getpid()} (another wamkit train, since " in err
    assert "Traceback" not in err


def test_a_fresh_run_never_appends_to_a_dead_runs_files(tmp_path, tiny_data, capsys):
    from wamkit.cli import main

    overlay = run_overlay(tmp_path, tiny_data, steps=2, batch_size=2)
    run = tmp_path / "runs" / "dead"
    run.mkdir(parents=True)
    (run / "metrics.jsonl").write_text('{"step": 1, "loss": 3.0}\n')  # killed before its first checkpoint
    code = main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=dead"])
    assert code == 2
    assert f"holds files of an earlier run with no checkpoint (metrics.jsonl), so there is nothing to resume; remove " \
           f"the folder (rm -r {run}) or choose another train.name" in capsys.readouterr().err  # no --resume advice
    assert (run / "metrics.jsonl").read_text() == '{"step": 1, "loss": 3.0}\n'


def test_a_lock_left_by_a_dead_process_is_taken_over_with_a_note(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    (tmp_path / ".lock").write_text(f'{{"pid": {dead.stdout.strip()}, "what": "wamkit train", "since": "then"}}\n')
    said = []
    with FolderLock(tmp_path, "wamkit eval", said.append):
        pass
    assert said == [f"{tmp_path}: taking over from wamkit train (process {dead.stdout.strip()}, no longer running)"]
    said.clear()
    with FolderLock(tmp_path, "wamkit eval", said.append):  # a clean release leaves nothing to take over
        pass
    assert said == []


def test_two_evaluations_into_one_folder_are_refused(tmp_path, capsys):
    from wamkit.cli import main

    out = tmp_path / "eval"
    with FolderLock(out, "wamkit eval"):
        code = main(["eval", "--checkpoint", "expert", "--episodes", "1", "--tasks", "reach-v3", "--out", str(out)])
    assert code == 2
    assert f"{out} is in use by process {os.getpid()} (wamkit eval" in capsys.readouterr().err


def test_resume_refuses_an_edited_config_and_trains_longer_only_on_request(tmp_path, tiny_data, capsys):
    import yaml

    from wamkit.cli import main
    from wamkit.core.runs import resolve

    overlay = run_overlay(tmp_path, tiny_data, steps=2, batch_size=2, save_every=2)
    assert main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", "train.name=r"]) == 0
    run = tmp_path / "runs" / "r"
    path = run / "config.yaml"
    original = path.read_text()
    data = yaml.safe_load(original)
    data["config"]["train"]["lr"] = 1e-2
    data["config"]["train"]["steps"] = 4
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    capsys.readouterr()
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert f"{path} differs from the config checkpoint 0000002 was trained with (train.lr: 0.0003 -> 0.01; " \
           f"train.steps: 2 -> 4)" in err and "--steps N" in err
    # eval and load_policy read the config that travels with the weights, not the edited file
    assert resolve(run)[0] == run / "checkpoints" / "0000002"
    path.write_text(original)
    assert main(["train", "--resume", str(run), "--steps", "4"]) == 0
    assert yaml.safe_load(path.read_text())["config"]["train"]["steps"] == 4
    assert '"key": "train.steps", "from": 2, "to": 4' in (run / "changes.jsonl").read_text()
    assert (run / "checkpoints" / "0000004").is_dir()
    assert main(["train", "--resume", str(run), "--steps", "3"]) == 2  # fewer steps than done
