"""`wamkit train`: exact resume, data-parallel parity, atomic checkpoints, refusals."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from model_helpers import run_overlay
from safetensors.torch import load_file

from wamkit.core.config.presets import resolve
from wamkit.core.weights import CheckpointError
from wamkit.runtime.train import checkpoint as ck
from wamkit.runtime.train.trainer import Trainer, TrainingError, lr_lambda
from wamkit.testing.datasets import write_tiny_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data") / "tiny", episodes=2, frames=20)


def _overlay(tmp_path, dataset, **train):
    return run_overlay(tmp_path, dataset, **train)


def _losses(run):
    from wamkit.runtime.train.plot import read_metrics

    return [(r["step"], r["loss"], r["loss/video"], r["loss/action"]) for r in read_metrics(run)]


def test_resume_reproduces_the_uninterrupted_run_exactly(tmp_path, dataset):
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset)])
    a = Trainer(cfg, tmp_path / "runs" / "a", log=lambda m: None)
    a.train()
    b = Trainer(cfg, tmp_path / "runs" / "b", log=lambda m: None)
    b.train(stop_after=3)
    assert ck.latest(tmp_path / "runs" / "b").name == "0000003"
    b2 = Trainer(ck.read_run_config(tmp_path / "runs" / "b"), tmp_path / "runs" / "b", resume=True, log=lambda m: None)
    assert b2.step == 3
    b2.train()
    assert _losses(tmp_path / "runs" / "a") == _losses(tmp_path / "runs" / "b")
    wa = load_file(str(ck.latest(tmp_path / "runs" / "a") / "model.safetensors"))
    wb = load_file(str(ck.latest(tmp_path / "runs" / "b") / "model.safetensors"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_run_directory_layout(tmp_path, dataset):
    cfg = resolve("mt-wam", [_overlay(tmp_path, dataset, steps=3)])
    run = tmp_path / "runs" / "layout"
    Trainer(cfg, run, log=lambda m: None).train()
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["versions"]["wamkit"] and saved["versions"]["schema"] == 1 and "testplugin" in saved["versions"]["plugins"]
    from wamkit.core.plan import follow_geometry, geometry

    filled = follow_geometry(cfg, geometry(cfg))  # teacher horizons written in: the geometry's future frames
    assert saved["config"]["model"]["teachers"]["tracker"]["horizon"] == geometry(cfg).future_frames
    assert ck.read_run_config(run) == filled
    last = ck.latest(run)
    assert sorted(p.name for p in last.iterdir()) == ["checksums.json", "config.yaml", "model.safetensors", "normalization.json",
                                                       "optimizer.safetensors", "trainer.json"]
    assert ck.resolve(last) == (last, last) and ck.read_run_config(last) == filled  # the folder loads on its own
    stats = json.loads((last / "normalization.json").read_text())
    assert stats["mode"] == "minmax" and len(stats["stats"]["action"]["min"]) == 4
    keys = load_file(str(last / "model.safetensors"))
    assert not any(k.startswith(("codec", "text")) for k in keys)  # frozen encoders stay out


def test_a_kill_during_save_leaves_the_previous_checkpoint(tmp_path, dataset, monkeypatch):
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset)])
    run = tmp_path / "runs" / "kill"
    tr = Trainer(cfg, run, log=lambda m: None)
    tr.train(stop_after=3)
    good = ck.latest(run)
    real = ck.save_atomic

    def dying(tensors, path, metadata=None):
        if Path(path).name == "optimizer.safetensors":
            raise KeyboardInterrupt("killed mid-save")
        return real(tensors, path, metadata)

    monkeypatch.setattr(ck, "save_atomic", dying)
    with pytest.raises(KeyboardInterrupt):
        tr.train()
    assert ck.latest(run) == good
    monkeypatch.setattr(ck, "save_atomic", real)
    again = Trainer(ck.read_run_config(run), run, resume=True, log=lambda m: None)
    assert again.step == 3
    again.train()
    assert ck.latest(run).name == "0000006"


def test_resume_with_a_mismatching_checkpoint_is_refused(tmp_path, dataset):
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, steps=3)])
    run = tmp_path / "runs" / "mismatch"
    Trainer(cfg, run, log=lambda m: None).train()
    data = yaml.safe_load((run / "config.yaml").read_text())
    data["config"]["model"]["dims"]["num_layers"] = 2
    (run / "config.yaml").write_text(yaml.safe_dump(data))
    before = (run / "metrics.jsonl").read_text()
    # the edited run config is refused first, naming the change
    with pytest.raises(TrainingError, match=r"differs from the config checkpoint 0000003 was trained with "
                                            r"\(model.dims.num_layers: 4 -> 2\)"):
        Trainer(ck.read_run_config(run), run, resume=True, log=lambda m: None)
    # a checkpoint whose weights do not fit the model (its own config edited too) is refused by shape
    ckpt_cfg = run / "checkpoints" / "0000003" / "config.yaml"
    ckpt_cfg.write_text((run / "config.yaml").read_text())
    state = ck.read_trainer_state(run / "checkpoints" / "0000003")
    state["config_identity"] = ck.config_identity(data["config"])
    (run / "checkpoints" / "0000003" / "trainer.json").write_text(__import__("json").dumps(state))
    with pytest.raises(CheckpointError, match="config.yaml: its content differs from the sha256"):
        Trainer(ck.read_run_config(run), run, resume=True, log=lambda m: None)  # edited after it was written
    ck.write_checksums(run / "checkpoints" / "0000003")  # as if written so: the weights' shapes refuse it
    with pytest.raises(CheckpointError, match="does not match the model"):
        Trainer(ck.read_run_config(run), run, resume=True, log=lambda m: None)
    assert (run / "metrics.jsonl").read_text() == before


def test_non_finite_loss_names_step_target_and_checkpoint(tmp_path, dataset, monkeypatch):
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, save_every=2)])
    tr = Trainer(cfg, tmp_path / "runs" / "nan", log=lambda m: None)
    target = tr.model.targets["action"]
    real, calls = target.loss, []

    def bad(pred, batch):
        calls.append(1)
        out = real(pred, batch)
        return type(out)(out.loss * float("nan"), out.metrics) if len(calls) == 3 else out

    monkeypatch.setattr(target, "loss", bad)
    with pytest.raises(TrainingError, match=r"non-finite loss at step 3 \(target\(s\): action\); last good checkpoint: .*0000002"):
        tr.train()


def test_lr_schedule_warmup_then_cosine_to_floor():
    f = lr_lambda(100, 0.05, 0.01)
    assert [round(f(s), 4) for s in range(5)] == [0.2, 0.4, 0.6, 0.8, 1.0]
    assert f(5) == pytest.approx(1.0) and f(99) == pytest.approx(0.01, abs=1e-3)
    assert all(f(s) >= f(s + 1) for s in range(5, 99))


def test_cli_refuses_to_overwrite_a_run_and_plots(tmp_path, dataset):
    from wamkit.cli import main

    cfg = _overlay(tmp_path, dataset, steps=2, save_every=2)
    assert main(["train", "--preset", "fast-wam", "--config", str(cfg), "--set", "train.name=cli"]) == 0
    run = tmp_path / "runs" / "cli"
    assert (run / "loss.png").read_bytes()[:4] == b"\x89PNG"
    assert main(["train", "--preset", "fast-wam", "--config", str(cfg), "--set", "train.name=cli"]) == 2
    assert main(["plot", str(run), "--out", str(tmp_path / "p.png")]) == 0 and (tmp_path / "p.png").exists()
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2


@pytest.mark.slow
def test_two_processes_match_one_and_a_signal_to_one_rank_stops_both(tmp_path, dataset):
    """DDP at half the per-rank batch equals one process; SIGTERM to rank 1 alone stops both
    ranks after the same step with one checkpoint, and the resumed run still equals the reference."""
    import signal
    import time

    from proc_helpers import descendants

    one = _overlay(tmp_path, dataset, steps=10, batch_size=4, save_every=10, log_every=1, name="one")
    two = _overlay(tmp_path, dataset, steps=10, batch_size=2, save_every=10, log_every=1, name="two")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--standalone",
                "-m", "wamkit", "train"]
    Trainer(resolve("fast-wam", [one]), tmp_path / "runs" / "one", log=lambda m: None).train()  # the reference
    run = tmp_path / "runs" / "two"
    # rank 1 waits after step 2 for its signal (wamkit.runtime.procs.pause_point), rank 0 for rank 1
    paused = tmp_path / "paused"
    pause = {"WAMKIT_PAUSE_AFTER_STEP": "2", "WAMKIT_PAUSE_RANK": "1", "WAMKIT_PAUSE_FILE": str(paused)}
    proc = subprocess.Popen([*torchrun, "--preset", "fast-wam", "--config", str(two)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env={**env, **pause})
    deadline = time.monotonic() + 300
    while not paused.exists():
        assert proc.poll() is None and time.monotonic() < deadline, "DDP training ended before step 2"
        time.sleep(0.05)
    rank1 = [p for p in descendants(proc.pid) if b"RANK=1\x00" in Path(f"/proc/{p}/environ").read_bytes()
             and b"LOCAL_RANK=1" in Path(f"/proc/{p}/environ").read_bytes()]
    os.kill(min(rank1), signal.SIGTERM)  # the rank itself (its loader workers, if any, are its children)
    out, _ = proc.communicate(timeout=300)
    assert "exitcode  : 4" in out or "exitcode: 4" in out, out[-3000:]  # torchrun reports the ranks' exit status
    assert "stopped by SIGTERM" in out and "stopped by a stop signal on another rank" in out  # rank 1, rank 0
    stopped = _losses(run)[-1][0]
    assert stopped == 2 and ck.latest(run).name == f"{stopped:07d}"
    r = subprocess.run([*torchrun, "--resume", str(run)], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    la, lb = _losses(tmp_path / "runs" / "one"), _losses(run)
    assert [s for s, *_ in la] == [s for s, *_ in lb] == list(range(1, 11))
    for a, b in zip(la, lb):
        assert a[1:] == pytest.approx(b[1:], rel=1e-5, abs=1e-6)
    wa = load_file(str(ck.latest(tmp_path / "runs" / "one") / "model.safetensors"))
    wb = load_file(str(ck.latest(run) / "model.safetensors"))
    assert all(torch.allclose(wa[k], wb[k], atol=1e-5) for k in wa)


def test_the_thread_policy_is_applied_and_recorded(tmp_path, dataset):
    from wamkit.runtime.threads import available_cores

    said = []
    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, steps=2, save_every=2, threads=0)])
    before = torch.get_num_threads()
    try:
        Trainer(cfg, tmp_path / "runs" / "adaptive", log=said.append).train()
        rows = [json.loads(line) for line in (tmp_path / "runs" / "adaptive" / "metrics.jsonl").read_text().splitlines()]
        assert all(1 <= r["threads"] <= available_cores() for r in rows)
        mode = "adaptive" if available_cores() > 1 else "fixed"
        assert (f"threads: {available_cores()} of {available_cores()} available cores ({mode}; train.threads); "
                f"loader workers: 0 (train.num_workers)") in said
        assert all(r["loader_workers"] == 0 for r in rows)
        cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, steps=1, save_every=1, threads=1, name="one")])
        Trainer(cfg, tmp_path / "runs" / "one", log=said.append).train()
        assert json.loads((tmp_path / "runs" / "one" / "metrics.jsonl").read_text())["threads"] == 1
        assert any(m.startswith("threads: 1 of") and "(fixed; train.threads)" in m for m in said)
    finally:
        torch.set_num_threads(before)


def test_loader_workers_follow_the_cores_and_the_length_of_the_run():
    from wamkit.runtime.train.pipeline import loader_workers

    t = resolve("fast-wam").train
    long, short = t.model_copy(update={"steps": 800}), t.model_copy(update={"steps": 20})
    assert [loader_workers(long, cores=c) for c in (1, 2, 4, 8, 32)] == [0, 0, 1, 2, 4]
    assert loader_workers(short, cores=32) == 0  # start-up would cost more than it saves
    assert loader_workers(long, "cuda", cores=16) == 8 and loader_workers(long, "cuda", cores=4) == 3
    assert loader_workers(long.model_copy(update={"num_workers": 3}), cores=2) == 3  # a set value is kept


def test_tensorboard_sink_out_of_the_box(tmp_path, dataset):
    """tensorboard is a dependency: train.tensorboard=true writes event files whose scalars are the
    run's own metrics (read back with TensorBoard's reader)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, steps=2, tensorboard=True)])
    run = tmp_path / "runs" / "tb"
    Trainer(cfg, run, log=lambda m: None).train()
    (events,) = (run / "tensorboard").glob("events.*")
    acc = EventAccumulator(str(events))
    acc.Reload()
    metrics = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    loss = [k for k in acc.Tags()["scalars"] if k == "loss" or k.startswith("loss")]
    assert loss, acc.Tags()["scalars"]
    got = [e.value for e in acc.Scalars(loss[0])]
    assert got == pytest.approx([m[loss[0]] for m in metrics if loss[0] in m], rel=1e-5)


def test_loader_workers_after_the_parent_decoded(tmp_path, dataset):
    from wamkit.runtime.train.pipeline import make_loader, open_dataset

    cfg = resolve("fast-wam", [_overlay(tmp_path, dataset, num_workers=2)])
    ds, _ = open_dataset(cfg)
    ds[0]  # the parent opens video decoders first; workers must not inherit them
    batches = list(make_loader(ds, cfg.train, 0, 3))
    assert len(batches) == 3 and batches[0]["video"].shape == (4, 3, 5, 32, 64)
    sampler = make_loader(ds, cfg.train, 0, 3).batch_sampler
    for m, b in enumerate(batches):  # the batches are the sampler's, in order
        want = [ds[i]["frame_index"] for i in sampler.indices(m)]
        assert b["frame_index"] == want


@pytest.mark.slow
def test_fsdp_two_processes_match_one_and_resume(tmp_path, dataset):
    one = _overlay(tmp_path, dataset, steps=4, batch_size=4, save_every=2, name="one")
    fsdp = _overlay(tmp_path, dataset, steps=4, batch_size=2, save_every=2, name="fsdp", parallel="fsdp")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--standalone",
                "-m", "wamkit", "train"]
    Trainer(resolve("fast-wam", [one]), tmp_path / "runs" / "one", log=lambda m: None).train()  # the reference
    r = subprocess.run([*torchrun, "--preset", "fast-wam", "--config", str(fsdp), "--stop-after", "2"],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run([*torchrun, "--resume", str(tmp_path / "runs" / "fsdp")],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    la, lb = _losses(tmp_path / "runs" / "one"), _losses(tmp_path / "runs" / "fsdp")
    assert [s for s, *_ in lb] == [1, 2, 3, 4]
    for a, b in zip(la, lb):
        assert a[1:] == pytest.approx(b[1:], rel=1e-5, abs=1e-6)
    wa = load_file(str(ck.latest(tmp_path / "runs" / "one") / "model.safetensors"))
    wb = load_file(str(ck.latest(tmp_path / "runs" / "fsdp") / "model.safetensors"))
    assert set(wa) == set(wb) and all(torch.allclose(wa[k], wb[k], atol=1e-5) for k in wa)


def test_the_no_world_model_control_trains_on_actions_alone_and_acts(tmp_path, dataset):
    """``fast-wam-no-video`` trains end to end on real data with the action loss only, and its
    checkpoint acts through the evaluation policy (Fast-WAM's cached replan)."""
    import math

    from wamkit.runtime.eval.policy import WamPolicy
    from wamkit.runtime.train.plot import read_metrics

    cfg = resolve("fast-wam-no-video", [_overlay(tmp_path, dataset, steps=2, save_every=2, log_every=1)])
    Trainer(cfg, tmp_path / "runs" / "control", log=lambda m: None).train()
    rows = read_metrics(tmp_path / "runs" / "control")
    assert [k for k in rows[-1] if k.startswith("loss/")] == ["loss/action"]
    assert all(math.isfinite(r["loss"]) and r["loss"] == r["loss/action"] for r in rows)
    policy = WamPolicy(tmp_path / "runs" / "control")
    images = {c: torch.rand(1, 3, *policy.image_sizes[c]) for c in policy.cameras}
    ref, text = policy.encode(images, ["reach-v3"])
    g = policy.model.asm.geometry
    actions = policy.model.sample_actions(ref, text, torch.zeros(1, g.proprio_dim), steps=2)
    assert actions.shape == (1, g.action_horizon, g.action_dim) and torch.isfinite(actions).all()
    from wamkit.runtime.imagine import imagine

    with pytest.raises(ValueError, match="'no-future' lays out no future video .*nothing to imagine"):
        imagine(tmp_path / "runs" / "control", tmp_path / "imagined", clips=1, split="train", log=lambda m: None)
    assert not (tmp_path / "imagined").exists()


@pytest.mark.parametrize("preset", ["mt-wam-no-features", "mt-wam-actions-read-features", "mt-wam-branch-m5",
                                    "mt-wam-branch-m10", "mt-wam-branch-m20"])
def test_mt_wam_ablation_presets_train(tmp_path, dataset, preset):
    """Each ablation trains end to end (real teachers, real data) with its own targets and branch depth."""
    import math

    from wamkit.runtime.train.plot import read_metrics

    cfg = resolve(preset, [_overlay(tmp_path, dataset, steps=2, save_every=2, log_every=1)])
    trainer = Trainer(cfg, tmp_path / "runs" / preset, log=lambda m: None)
    trainer.train()
    rows = read_metrics(tmp_path / "runs" / preset)
    want = {"video", "action", "motion"} | ({"features"} if preset != "mt-wam-no-features" else set())
    assert {k.split("/", 1)[1] for k in rows[-1] if k.startswith("loss/")} == want
    assert all(math.isfinite(r[k]) for r in rows for k in r if k.startswith("loss"))
    assert all(0.0 <= r["motion/visible"] <= 1.0 for r in rows)  # a target's own metric reaches the log
    layers = cfg.model.dims.num_layers
    depth = cfg.model.branch.depth or max(1, round(cfg.model.branch.fraction * layers))
    assert trainer.model.branch.fork_layer == layers - depth
    assert ck.latest(tmp_path / "runs" / preset).name == "0000002"
