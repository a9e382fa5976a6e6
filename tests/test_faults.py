"""Fault injection: bad names, pointers and values each end in one clear line, never a
traceback, and nothing outside the folders they name is touched."""

from __future__ import annotations

import pytest

from wamkit.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err.strip().splitlines()


@pytest.mark.parametrize("name", ["../escape", "/abs", "a/b", ".hidden", ".."])
def test_a_run_name_that_leaves_run_dir_is_refused(capsys, name):
    code, lines = _run(capsys, "check", "--preset", "fast-wam", "--set", f"train.name={name}")
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith(f"train.name: {name!r} is not one folder name")


def test_a_checkpoint_pointer_outside_the_run_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.yaml").write_text("name: x\n")
    (run / "last").write_text("../../elsewhere\n")
    code, lines = _run(capsys, "eval", "--checkpoint", str(run), "--out", str(tmp_path / "e"))
    assert code == 2
    assert lines == [f"wamkit eval: {run}/last: names '../../elsewhere', not a checkpoint folder inside "
                     f"{run}/checkpoints"]
    assert not (tmp_path / "e").exists()


@pytest.mark.parametrize("task", ["../../x", "nosuch-v3"])
def test_an_unknown_or_escaping_task_is_refused_before_anything_runs(tmp_path, capsys, task):
    out = tmp_path / "e"
    code, lines = _run(capsys, "eval", "--checkpoint", "expert", "--tasks", task, "--episodes", "1", "--out", str(out))
    assert code == 2 and len(lines) == 1
    assert lines[0].startswith(f"wamkit eval: --tasks: unknown Meta-World task(s) {task!r}")
    assert not out.exists()


def test_a_preset_whose_name_is_not_a_folder_name_is_refused(tmp_path):
    from wamkit.core.registry import PluginError, preset_name

    (tmp_path / "p.yaml").write_text("name: ../up\n")
    with pytest.raises(PluginError, match=r"preset name '../up' must be letters, digits"):
        preset_name(tmp_path / "p.yaml", None, "someplugin")


def test_values_the_run_cannot_honour_are_refused_in_one_line(capsys):
    code, lines = _run(capsys, "check", "--preset", "fast-wam", "--set", "data.prompt_template=Do {what} now")
    assert code == 2 and lines == ["data.prompt_template: unknown placeholder {what} in 'Do {what} now' (allowed: "
                                   "{task}; write {{ or }} for a literal brace) (got 'Do {what} now')"]
    for argv in (["train", "--preset", "fast-wam", "--stop-after", "-1"],
                 ["eval", "--checkpoint", "expert", "--threads", "0"], ["eval", "--checkpoint", "expert", "--episodes", "x"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert "error: argument" in err and "Traceback" not in err


def test_cuda_without_a_gpu_is_refused_naming_the_field(tmp_path):
    import torch

    from wamkit.runtime.train.trainer import RunRefused, _device

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    with pytest.raises(RunRefused, match=r"train.device: 'cuda', but torch .* sees no CUDA device here"):
        _device(type("T", (), {"device": "cuda"})())


def test_a_torn_metrics_line_and_replayed_rows_are_dropped_on_resume(tmp_path):
    from wamkit.runtime.train.checkpoint import trim_metrics

    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 1, "loss": 2}\n{"step": 2, "loss": 1}\n{"step": 3, "loss": 0.5}\n{"step": 4, "lo')
    assert trim_metrics(path, 2) == 2
    assert path.read_text() == '{"step": 1, "loss": 2}\n{"step": 2, "loss": 1}\n'


def test_a_damaged_episode_result_is_named_and_run_again(tmp_path):
    from wamkit.runtime.eval.harness import _episode_done

    said = []
    good, torn = tmp_path / "good.json", tmp_path / "torn.json"
    good.write_text('{"success": true, "steps": 12}')
    torn.write_text('{"success": tr')
    assert _episode_done(good, said.append) and said == []
    assert not _episode_done(torn, said.append) and not torn.exists()
    assert said[0].startswith(f"eval: {torn} is damaged (JSONDecodeError") and said[0].endswith("running that episode again")


def test_a_policy_that_emits_non_finite_actions_is_an_error_not_a_failure(tmp_path):
    import numpy as np

    from wamkit.core.simulators import SimEnv
    from wamkit.runtime.eval.harness import run_episode
    from wamkit.runtime.eval.protocol import PolicyError

    class NaNPolicy:
        name = "nan"
        replan_ms: list = []

        def reset(self):
            pass

        def act(self, observation):
            return np.full(4, np.nan)

    class OneStepEnv(SimEnv):
        instruction = "x"

        def reset(self, seed, episode=0):
            return {}

        def step(self, action):
            raise AssertionError("a non-finite action must never reach the simulator")

    with pytest.raises(PolicyError, match=r"policy 'nan' returned a non-finite action at step 1 of reach-v3 episode 0"):
        run_episode(NaNPolicy(), OneStepEnv(), "reach-v3", "clean", 0, 0, 5, False)


def test_a_malformed_run_config_or_an_incomplete_checkpoint_is_one_line(tmp_path, capsys):
    run = tmp_path / "r"
    (run / "checkpoints" / "0000001").mkdir(parents=True)
    (run / "config.yaml").write_text("config:\n  train: [1, 2\n")
    code, lines = _run(capsys, "train", "--resume", str(run))
    assert code == 2 and lines == [f"{run}/config.yaml: unreadable at line 3 (ParserError: while parsing a flow sequence)"]
    (run / "checkpoints" / "0000001" / "trainer.json").write_text("{}")  # no weights beside it
    (run / "last").write_text("0000001\n")
    code, lines = _run(capsys, "eval", "--checkpoint", str(run), "--out", str(tmp_path / "e"))
    assert code == 2 and lines == [f"wamkit eval: {run}: run has no complete checkpoint yet (`last` names no "
                                   f"checkpoint folder with model.safetensors and trainer.json)"]
