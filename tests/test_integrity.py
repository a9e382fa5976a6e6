"""Checkpoint integrity (issue 32): every file of a checkpoint carries its sha256, the weights record
what they were trained as, and no symbolic link brings another run's checkpoint in — each fault is
one line naming the file, and a resume falls back to the newest checkpoint that verifies, saying so."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from model_helpers import run_overlay
from safetensors import safe_open

from wamkit.cli import main
from wamkit.core.errors import CheckpointError
from wamkit.core.runs import CHECKSUMS_FILE, COMPOSITION_KEY, file_digest, resolve, write_checksums
from wamkit.testing.datasets import write_tiny_dataset

TINY_VAE = {"latent_codec": {"type": "conv-vae", "channels": 4, "width": 8,
                             "fit": {"steps": 10, "batch_size": 4, "crop": 16, "windows": 12, "holdout_every": 3}}}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two finished tiny runs on one dataset: fast-wam (checkpoints 3 and 6) and fast-wam-idm (the
    same parameter keys, another mask policy)."""
    tmp = tmp_path_factory.mktemp("integrity")
    data = write_tiny_dataset(tmp / "tiny", episodes=2, frames=12)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("WAMKIT_CACHE", str(tmp / "cache"))
        for preset in ("fast-wam", "fast-wam-idm"):  # a data-fitted codec, so the run and its checkpoints hold one
            assert main(["train", "--preset", preset, "--config", str(run_overlay(tmp, data, TINY_VAE)),
                         "--set", f"train.name={preset}"]) == 0
    return tmp / "runs"


@pytest.fixture
def run(tmp_path, runs, capsys):
    capsys.readouterr()
    return Path(shutil.copytree(runs / "fast-wam", tmp_path / "r", ignore=shutil.ignore_patterns(".lock")))


def _flip(path: Path, at: int | None = None) -> None:
    """Flip one bit in the tensor data (past the header), leaving the file readable."""
    data = bytearray(path.read_bytes())
    data[len(data) - 16 if at is None else at] ^= 0x01
    path.write_bytes(bytes(data))


def _last_err(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


def test_a_checkpoint_records_every_file_and_what_its_weights_are(run):
    ck = run / "checkpoints" / "0000006"
    sums = json.loads((ck / CHECKSUMS_FILE).read_text())["sha256"]
    assert set(sums) == {p.name for p in ck.iterdir()} - {CHECKSUMS_FILE}
    assert {"model.safetensors", "optimizer.safetensors", "codec.safetensors", "config.yaml"} <= set(sums)
    assert all(file_digest(ck / n) == d for n, d in sums.items())
    with safe_open(str(ck / "model.safetensors"), framework="pt") as h:
        comp = json.loads(h.metadata()[COMPOSITION_KEY])
    assert comp["preset"] == "fast-wam" and comp["mask_policy"]["type"] == "uncond"
    assert comp["targets"] == {"action": "action-flow", "video": "video-flow"}


def test_a_flipped_weight_bit_is_named_by_eval_and_resume_falls_back_saying_so(run, capsys):
    ck6 = run / "checkpoints" / "0000006"
    _flip(ck6 / "model.safetensors")
    with pytest.raises(CheckpointError, match=f"^{ck6}/model.safetensors: its content differs from the sha256"):
        resolve(run)
    code = main(["eval", "--checkpoint", str(run), "--episodes", "1", "--out", str(run.parent / "ev")])
    assert code != 0 and f"{ck6}/model.safetensors: its content differs" in _last_err(capsys)
    # a resume goes back to the newest checkpoint that verifies, and says which and why
    assert main(["train", "--resume", str(run), "--steps", "7"]) == 0
    out = capsys.readouterr()
    said = [line for line in (out.out + out.err).splitlines() if line.startswith("warning:")]
    assert said == [f"warning: {ck6}/model.safetensors: its content differs from the sha256 checksums.json recorded "
                    f"when it was written (damaged or replaced since); resuming from 0000003, the newest checkpoint "
                    f"that verifies (kept as checkpoints/.damaged-0000006)"]
    assert (run / "last").read_text().strip() == "0000007"
    # set aside, the damaged folder no longer counts as the newest for the rotation (keep 3)
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == [".damaged-0000006", "0000003", "0000006",
                                                                       "0000007"]
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == list(range(1, 8))  # steps 4-6 trained again from step 3


def test_a_changed_codec_is_named_in_the_checkpoint_and_in_the_run(run, capsys):
    ck6 = run / "checkpoints" / "0000006"
    shutil.copyfile(ck6 / "codec.safetensors", run / "codec.tmp")  # break the hard link: run and copy apart
    os.replace(run / "codec.tmp", run / "codec.safetensors")
    _flip(run / "codec.safetensors")
    with pytest.raises(CheckpointError, match=f"^{run}/codec.safetensors: differs from the codec checkpoint 0000006"):
        from wamkit.runtime.train.checkpoint import check_resumable

        check_resumable(run, ck6)
    _flip(ck6 / "codec.safetensors")
    with pytest.raises(CheckpointError, match=f"^{ck6}/codec.safetensors: its content differs"):
        resolve(ck6)


def test_weights_of_another_composition_with_the_same_keys_are_refused(run, runs, capsys):
    ck6 = run / "checkpoints" / "0000006"
    shutil.copyfile(runs / "fast-wam-idm" / "checkpoints" / "0000006" / "model.safetensors", ck6 / "model.safetensors")
    with pytest.raises(CheckpointError, match="its content differs"):
        resolve(run)  # the checksum catches the swap first
    write_checksums(ck6)  # a swap that also rewrote the checksums: the recorded composition still differs
    with pytest.raises(CheckpointError) as exc:
        resolve(run)
    assert str(exc.value) == (f"{ck6}/model.safetensors: weights trained as 'fast-wam-idm' (mask_policy.type: "
                              f"'idm'), but {ck6}/config.yaml is 'fast-wam' (mask_policy.type: 'uncond'); these "
                              f"weights belong to another composition")


def test_last_naming_a_link_to_another_run_is_refused(run, runs, tmp_path, capsys):
    other = Path(shutil.copytree(runs / "fast-wam-idm", tmp_path / "other", ignore=shutil.ignore_patterns(".lock")))
    (run / "checkpoints" / "0000099").symlink_to(other / "checkpoints" / "0000006")
    (run / "last").write_text("0000099")
    with pytest.raises(CheckpointError, match=rf"^{run}/last names '0000099': {run}/checkpoints/0000099 is a "
                                              r"symbolic link \(to .*other/checkpoints/0000006\); a run's checkpoints"):
        resolve(run)
    # resume: not the other run's weights; the run's own newest checkpoint, said in a warning
    assert main(["train", "--resume", str(run), "--steps", "7"]) == 0
    out = capsys.readouterr()
    assert any(line.startswith(f"warning: {run}/last names '0000099'") and line.endswith(
        "resuming from 0000006, the newest checkpoint that verifies") for line in (out.out + out.err).splitlines())
    # the rotation (keep 3) never deletes the link nor what it points at
    assert (run / "checkpoints" / "0000099").is_symlink() and (other / "checkpoints" / "0000006").is_dir()


def test_a_checkpoints_folder_that_links_to_another_runs_is_refused(run, runs, tmp_path):
    other = Path(shutil.copytree(runs / "fast-wam-idm", tmp_path / "other", ignore=shutil.ignore_patterns(".lock")))
    shutil.rmtree(run / "checkpoints")
    (run / "checkpoints").symlink_to(other / "checkpoints")
    with pytest.raises(CheckpointError, match=rf"^{run}/last names '\d+': {run}/checkpoints is a symbolic link "
                                              r"\(to .*other/checkpoints\)"):
        resolve(run)


def test_a_linked_checkpoint_folder_is_set_aside_not_written_through_on_resume(run, tmp_path, capsys):
    ck6 = run / "checkpoints" / "0000006"
    elsewhere = Path(shutil.move(ck6, tmp_path / "elsewhere"))
    ck6.symlink_to(elsewhere)
    before = {p.name: file_digest(p) for p in elsewhere.iterdir()}
    assert main(["train", "--resume", str(run), "--steps", "7"]) == 0  # saves 6 and 7 again
    out = capsys.readouterr()
    assert any(line.startswith(f"warning: {run}/last names '0000006': {ck6} is a symbolic link") and line.endswith(
        "resuming from 0000003, the newest checkpoint that verifies") for line in (out.out + out.err).splitlines())
    assert "could not be written" not in out.err and (run / "last").read_text().strip() == "0000007"
    assert ck6.is_dir() and not ck6.is_symlink() and resolve(ck6)[1] == ck6
    assert (run / "checkpoints" / ".linked-0000006").is_symlink()  # kept, out of the rotation
    assert {p.name: file_digest(p) for p in elsewhere.iterdir()} == before  # nothing written through the link


def test_a_linked_file_inside_a_checkpoint_is_refused(run, runs):
    ck6 = run / "checkpoints" / "0000006"
    (ck6 / "normalization.json").unlink()
    (ck6 / "normalization.json").symlink_to(runs / "fast-wam-idm" / "checkpoints" / "0000006" / "normalization.json")
    with pytest.raises(CheckpointError, match=rf"{ck6}/normalization.json is a symbolic link"):
        resolve(run)


def test_a_dangling_last_resumes_from_the_intact_checkpoint(run, capsys):
    (run / "last").write_text("0000042")
    assert main(["train", "--resume", str(run), "--steps", "7"]) == 0
    out = capsys.readouterr()
    assert f"warning: {run}/last names no complete checkpoint; resuming from 0000006, the newest checkpoint that " \
           f"verifies" in out.out + out.err


def test_typed_values_are_checked_not_coerced(tmp_path, capsys, monkeypatch):
    def check(*sets: str, config: Path | None = None) -> tuple[int, str]:
        code = main(["check", "--preset", "fast-wam", *(["--config", str(config)] if config else []),
                     *[x for s in sets for x in ("--set", s)]])
        return code, _last_err(capsys)

    assert check("train.lr=.inf") == (2, "train.lr: must be a finite number (got inf)")
    assert check("train.steps=1e23")[0] == 2 and "train.steps" in check("train.steps=1e23")[1]
    assert check("train.betas=[0.9, 1.5]")[0] == 2
    code, line = check("description=" + "x" * 1001)
    assert code == 2 and line.startswith("description: ")
    code, line = check("description=" + "x" * 100_000)  # refused in a short line, not echoed
    assert code == 2 and line == "description: String should have at most 1000 characters (got '" + "x" * 59 + \
        "... (100,000 characters))"
    code, line = check("description=!!python/object/apply:os.system [ls]")
    assert code == 2 and line.startswith("--set description=!!python/object/apply:os.system [ls]: the value is not "
                                         "YAML (could not determine a constructor for the tag")
    dup = tmp_path / "dup.yaml"
    dup.write_text("train:\n  lr: 1.0e-3\n  steps: 5\n  lr: 2.0e-3\n")
    assert check(config=dup) == (2, f"{dup}: invalid YAML at line 4: key 'lr' given twice (line 2 and line 4); "
                                    f"keep one")
    # every path field expands ~ and $VARS the same way; an unset variable is named
    from wamkit.core.config.presets import resolve as resolve_config

    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("WAMKIT_TEST_ROOT", str(tmp_path / "data"))
    monkeypatch.delenv("NOPE", raising=False)
    cfg = resolve_config("fast-wam", sets=["train.run_dir=~/runs", "model.init_from=${WAMKIT_TEST_ROOT}/run",
                                           "data.datasets=[{root: $WAMKIT_TEST_ROOT/ds}]"])
    assert cfg.train.run_dir == f"{tmp_path}/home/runs"
    assert cfg.model.init_from == f"{tmp_path}/data/run" and cfg.data.datasets[0].root == f"{tmp_path}/data/ds"
    assert check("train.run_dir=${NOPE}/x") == (2, "train.run_dir: names the environment variable NOPE, which is "
                                                   "not set (got '${NOPE}/x')")
    # command-line numbers have ranges
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--checkpoint", str(tmp_path), "--ensemble", "-5"])
    assert exc.value.code == 2 and "argument --ensemble: -5 is not in [0, 100]" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # argparse would keep the last silently
        main(["eval", "--checkpoint", str(tmp_path), "--episodes", "3", "--episodes=5"])
    assert exc.value.code == 2 and capsys.readouterr().err.strip().splitlines()[-1] == (
        "wamkit eval: error: --episodes given twice (as --episodes and --episodes); give it once")


def test_plot_names_a_damaged_metrics_line_and_skips_a_torn_last_one(tmp_path, capsys):
    run = tmp_path / "r"
    run.mkdir()
    rows = [json.dumps({"step": k, "loss": 1.0 / k}) for k in (1, 2, 3)]
    (run / "metrics.jsonl").write_text("\n".join([rows[0], "{not json", *rows[1:]]) + "\n")
    assert main(["plot", str(run)]) == 2
    assert _last_err(capsys) == (f"wamkit plot: {run}/metrics.jsonl: line 2 is not a metrics row (JSON with a "
                                 f"'step'): '{{not json'")
    (run / "metrics.jsonl").write_text("\n".join([*rows, '{"step": 4, "lo']))  # killed mid-write
    assert main(["plot", str(run)]) == 0 and (run / "loss.png").is_file()


def test_an_evaluation_folder_with_no_episode_takes_the_new_manifest(tmp_path):
    from wamkit.runtime.eval.harness import EvalError, check_results_dir, episode_path

    first = {"policy": {"weights": "a", "sha256": "1", "batch": 1}, "spec": {"episodes": 3}}
    again = {"policy": {"weights": "a", "sha256": "2", "batch": 1}, "spec": {"episodes": 3}}
    check_results_dir(tmp_path, first)  # e.g. the first attempt then failed on a damaged checkpoint
    check_results_dir(tmp_path, again)  # no episode under it: the folder is taken over
    assert json.loads((tmp_path / "eval.json").read_text()) == again
    path = episode_path(tmp_path, "clean", "reach-v3", 0)
    path.parent.mkdir(parents=True)
    path.write_text("{}")
    with pytest.raises(EvalError, match="holds results of another evaluation .*policy.sha256: '2' -> '1'"):
        check_results_dir(tmp_path, first)


def test_codec_weights_that_are_not_safetensors_are_named_as_given(runs, tmp_path, capsys):
    import torch

    bad = tmp_path / "codec.pt"
    torch.save({"w": torch.zeros(2)}, bad)
    model = {"latent_codec": {**TINY_VAE["latent_codec"], "weights": str(bad)}}
    overlay = str(run_overlay(tmp_path, runs.parent / "tiny", model))
    for verb in ("check", "train"):  # check sees it from the config, as training would refuse it
        code = main([verb, "--preset", "fast-wam", "--config", overlay])
        line = _last_err(capsys)
        assert code == 2 and line.startswith(f"model.latent_codec.weights: {bad}: not a readable safetensors file"), line
    assert not (tmp_path / "runs" / "fast-wam").exists() or [
        p.name for p in (tmp_path / "runs" / "fast-wam").iterdir()] == [".lock"]  # nothing the retry trips on


def test_init_from_a_damaged_run_is_named_when_a_run_starts_from_it(run, runs, tmp_path, capsys):
    _flip(run / "checkpoints" / "0000006" / "model.safetensors")
    overlay = run_overlay(tmp_path, runs.parent / "tiny", TINY_VAE)
    code = main(["train", "--preset", "fast-wam", "--config", str(overlay), "--set", f"model.init_from={run}"])
    assert code == 1 and _last_err(capsys) == (f"wamkit train: model.init_from: {run}/checkpoints/0000006/"
                                                f"model.safetensors: its content differs from the sha256 checksums.json "
                                                f"recorded when it was written (damaged or replaced since)")


def test_yaml_merge_keys_still_work_and_nested_commands_refuse_repeats(tmp_path, capsys):
    from wamkit.core.io import strict_yaml

    assert strict_yaml("b: &b {x: 1, y: 2}\nc: {<<: *b, x: 3}\n")["c"] == {"x": 3, "y": 2}
    with pytest.raises(SystemExit) as exc:
        main(["cache", "prune", "--older-than", "3", "--older-than", "5"])
    assert exc.value.code == 2 and capsys.readouterr().err.strip().splitlines()[-1] == (
        "wamkit cache prune: error: --older-than given twice (as --older-than and --older-than); give it once")


def test_a_libero_results_folder_with_episodes_is_not_taken_over(tmp_path):
    from wamkit.runtime.eval.harness import EvalError, check_results_dir, episode_path

    first = {"policy": {"sha256": "1", "batch": 1}, "spec": {}}
    check_results_dir(tmp_path, first)
    path = episode_path(tmp_path, "clean", "libero_object/0", 0)  # task names with a slash nest a folder
    path.parent.mkdir(parents=True)
    path.write_text("{}")
    with pytest.raises(EvalError, match="holds results of another evaluation"):
        check_results_dir(tmp_path, {"policy": {"sha256": "2", "batch": 1}, "spec": {}})
