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
