"""Any LeRobot dataset in: ``wamkit data inspect`` reads a dataset written by lerobot's own API
(another shape than the demo: one 96×128 camera, 2-d state and action, 10 fps), prints its
features and an overlay that passes ``wamkit check`` and trains as it is; ``check`` opens the
named datasets' metadata and names every disagreement (camera, feature, width, fps, root)."""

import pytest
import torch
import yaml

from wamkit.cli import main
from wamkit.core.config.presets import ConfigError, resolve
from wamkit.core.datasets import read_info, suggest_overlay
from wamkit.core.plan import plan
from wamkit.testing.datasets import write_tiny_dataset


@pytest.fixture(scope="module")
def other(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("other") / "wide", episodes=2, frames=20, cameras=("top",),
                              size=(96, 128), fps=10, action_dim=2, state_dim=2, repo_id="test/wide",
                              tasks=["push the block", "push the block left"])


def test_the_documented_worked_example_inspects_checks_and_trains(other, tmp_path, capsys, monkeypatch):
    """docs/lerobot.md's "your own dataset" commands, in order, on a dataset of another shape."""
    import shlex

    from test_doc_commands import worked_example

    monkeypatch.chdir(tmp_path)
    commands = worked_example("docs/lerobot.md", "tests/test_dataset_inspect.py")
    assert [shlex.split(c)[1] for c in commands] == ["data", "check", "train"]
    short = ["--set", "train.steps=2", "--set", "model.size=tiny", "--set", "model.dims.text_dim=384",
             "--set", "train.batch_size=2", "--set", "train.num_workers=0", "--set", "train.save_every=2",
             "--set", f"train.run_dir={tmp_path / 'runs'}"]
    outputs = []
    for cmd in commands:
        argv = shlex.split(cmd.replace("path/to/dataset", str(other)))[1:]
        assert main(argv + (short if argv[0] == "train" else [])) == 0, cmd
        outputs.append(capsys.readouterr().out)
    out = outputs[0]
    assert "10 fps, 2 episodes, 40 frames" in out and "camera  top: 96x128" in out
    assert "vector  observation.state: float32 [2]" in out and "episode_index" not in out
    assert "chunks of 16 actions = 1.6 s at 10 fps" in out and "'push the block'" in out
    data = yaml.safe_load((tmp_path / "overlay.yaml").read_text())["data"]
    assert data["cameras"] == ["top"] and data["image_size"] == [64, 80]  # height 64, the multiple of 16 nearest 3:4
    assert (data["proprio_dim"], data["action_dim"]) == (2, 2)
    assert data["datasets"] == [{"root": str(other.absolute()), "repo_id": "me/my-dataset"}]
    assert outputs[1].startswith("ok: fast-wam")
    assert (tmp_path / "runs" / "fast-wam" / "last").is_file()


def test_check_names_every_disagreement_with_the_datasets(other, tmp_path):
    from wamkit.testing.datasets import write_tiny_dataset as write

    fast = write(tmp_path / "fast", episodes=1, frames=4, cameras=("top",), size=(96, 128), fps=20, action_dim=2,
                 state_dim=2)
    overlay = suggest_overlay(read_info(other))
    sets = [f"data.datasets=[{{root: {other}}}, {{root: {fast}}}, {{root: {tmp_path / 'missing'}}}]",
            "data.cameras=[top, wrist]", "data.action_dim=3", "data.state_key=observation.joints"]
    path = tmp_path / "o.yaml"
    path.write_text(yaml.safe_dump(overlay))
    with pytest.raises(ConfigError) as err:
        plan(resolve("fast-wam", [path], sets), encoders=False, datasets=True)
    lines = err.value.lines
    assert any(line.startswith("data.datasets[2].root:") and "no such folder" in line for line in lines)
    assert any(line.startswith("data.cameras:") and "no camera 'wrist' (it has: top)" in line for line in lines)
    assert any(line.startswith("data.action_dim: is 3") and "has width 2" in line for line in lines)
    assert any(line.startswith("data.state_key:") and "1-d features: observation.state, action" in line
               for line in lines)
    assert any(line.startswith("data.datasets: the datasets must share one fps") for line in lines)

    (tmp_path / "broken" / "meta").mkdir(parents=True)
    (tmp_path / "broken" / "meta" / "info.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"data.datasets\[0\].root: .*info.json: unreadable LeRobot metadata"):
        plan(resolve("fast-wam", [path], [f"data.datasets=[{{root: {tmp_path / 'broken'}}}]"]), encoders=False,
             datasets=True)


def test_unset_data_fields_follow_the_dataset_and_set_ones_are_kept(other, tmp_path, capsys):
    from wamkit.core.plan import follow_datasets

    only_root = [f"data.datasets=[{{root: {other}}}]"]
    cfg = follow_datasets(resolve("fast-wam", [], only_root))
    d = cfg.data
    assert (d.cameras, d.proprio_dim, d.action_dim, tuple(d.image_size)) == (["top"], 2, 2, (64, 80))
    assert follow_datasets(cfg) is cfg  # idempotent: the filled fields count as set
    kept = follow_datasets(resolve("fast-wam", [], only_root + ["data.image_size=[48, 64]"])).data
    assert tuple(kept.image_size) == (48, 64) and kept.cameras == ["top"]
    demo = resolve("fast-wam", [], [])
    assert follow_datasets(demo) is demo
    assert main(["check", "--preset", "fast-wam", "--set", only_root[0]]) == 0
    assert "ok: fast-wam" in capsys.readouterr().out

    from wamkit.runtime.train.trainer import Trainer

    tiny = ["model.size=tiny", "model.dims.text_dim=384", "train.steps=1", "train.batch_size=2",
            "train.num_workers=0", f"train.run_dir={tmp_path}"]
    import shutil

    import wamkit

    copy = shutil.copytree(other, tmp_path / "copy")
    Trainer(resolve("fast-wam", [], [f"data.datasets=[{{root: {copy}}}]"] + tiny), tmp_path / "r",
            log=lambda m: None).train()
    written = yaml.safe_load((tmp_path / "r" / "config.yaml").read_text())["config"]["data"]
    assert written["cameras"] == ["top"] and written["image_size"] == [64, 80] and written["action_dim"] == 2
    assert written["resize"] == "pad"
    shutil.rmtree(copy)  # a trained model loads where its dataset is not (a robot, another machine)
    policy = wamkit.load_policy(tmp_path / "r")
    chunk = policy.predict_chunk({"top": torch.rand(1, 3, 96, 128)}, torch.zeros(1, 2), ["push the block"])
    assert chunk.shape == (1, policy.horizon, 2)
    with pytest.raises(ConfigError, match="no such folder"):  # but check and training name the missing root
        plan(follow_datasets(resolve("fast-wam", [], [f"data.datasets=[{{root: {copy}}}]"])), datasets=True)


def test_an_image_size_off_the_codec_multiple_names_the_nearest_sizes():
    with pytest.raises(ConfigError, match=r"data.image_size: 84x84 .* nearest sizes are 80x80 and 96x96 .*data.resize"):
        plan(resolve("fast-wam", [], ["data.image_size=[84, 84]"]), encoders=False)


def test_inspect_refuses_what_is_not_a_dataset(tmp_path, capsys):
    assert main(["data", "inspect", str(tmp_path)]) == 2
    assert "not a LeRobot dataset (no meta/info.json)" in capsys.readouterr().err


def test_cached_windows_are_keyed_by_the_resize_mode_only_where_it_changes_pixels(other, tmp_path):
    from wamkit.runtime.data.windows import resize_key

    square = write_tiny_dataset(tmp_path / "square", episodes=1, frames=3, cameras=("top",), size=(64, 64))
    for mode in ("pad", "crop", "stretch"):
        data = resolve("fast-wam", [], [f"data.resize={mode}", "data.cameras=[top]"]).data
        assert resize_key(data, [square]) == {}  # every mode gives the same pixels: old entries stay valid
        assert resize_key(data, [square, other]) == {"resize": mode}


def test_cameras_of_another_aspect_ratio_are_padded_cropped_or_stretched_as_configured():

    from wamkit.runtime.data.windows import fit_view, side_by_side

    ones = torch.ones(1, 3, 96, 128)  # 3:4 into 64x64
    pad = fit_view(ones, (64, 64), resize="pad")  # scaled by 1/2 to 48x64, centred
    assert pad.shape == (1, 3, 64, 64)
    assert torch.all(pad[..., 8:56, :] > 0.99) and torch.all(pad[..., :8, :] == 0) and torch.all(pad[..., 56:, :] == 0)
    crop = fit_view(ones, (64, 64), resize="crop")  # scaled by 2/3 to 64x85, centre 64 columns
    stretch = fit_view(ones, (64, 64), resize="stretch")
    assert crop.shape == stretch.shape == (1, 3, 64, 64) and torch.all(crop > 0.99) and torch.all(stretch > 0.99)
    ramp = torch.linspace(0, 1, 128).expand(1, 3, 96, 128).contiguous()  # brightness rises left to right
    assert fit_view(ramp, (64, 64), resize="crop")[..., 0].mean() > 0.1  # the left edge was cut away
    assert fit_view(ramp, (64, 64), resize="stretch")[..., 0].mean() < 0.02
    same = torch.rand(2, 3, 64, 64)
    assert all(torch.equal(fit_view(same, (64, 64), resize=m), same) for m in ("pad", "crop", "stretch"))
    two = side_by_side([ones, torch.ones(1, 3, 64, 64)], (64, 64), resize="pad")
    assert two.shape == (3, 1, 64, 128) and torch.all(two[:, :, :8, :64] == 0) and torch.all(two[:, :, :8, 64:] > 0.99)


def test_horizons_in_seconds_become_frames_at_the_datasets_fps(other, capsys):
    """``data.horizon_s`` / ``data.video_fps`` give the window in seconds: at 10 fps, 1.6 s of actions
    with video at 2.5 fps is 16 actions and every 4th frame; the horizon rounds to whole latent
    frames (stride × the codec's temporal factor); a stride that is not whole, or a frame field
    set to another window, is refused with both fields named."""
    from wamkit.core.plan import codec_geometry, follow_datasets, geometry

    root = [f"data.datasets=[{{root: {other}}}]"]
    cfg = follow_datasets(resolve("fast-wam", [], root + ["data.horizon_s=1.6", "data.video_fps=2.5"]))
    assert (cfg.data.num_frames, cfg.data.video_stride) == (17, 4)
    assert follow_datasets(cfg) is cfg  # a run's written config (both set, consistent) loads as it is
    tf = codec_geometry(cfg).temporal_factor
    rounded = follow_datasets(resolve("fast-wam", [], root + ["data.horizon_s=1.1", "data.video_fps=5"])).data
    assert rounded.video_stride == 2 and (rounded.num_frames - 1) % (2 * tf) == 0
    assert abs((rounded.num_frames - 1) / 10 - 1.1) <= tf * 2 / 10 / 2  # the nearest whole latent frames
    assert geometry(follow_datasets(resolve("fast-wam", [], root + ["data.horizon_s=0.1"]))).future_frames == 1
    odd = follow_datasets(resolve("fast-wam", [], root + ["data.horizon_s=1.6", "data.video_stride=3"])).data
    assert (odd.video_stride, odd.num_frames) == (3, 1 + 3 * tf)  # the default 17 frames never had to fit stride 3
    demo = follow_datasets(resolve("fast-wam", [], ["data.horizon_s=1.6"])).data  # the demo: 20 fps
    assert demo.num_frames == 33 and demo.video_stride == 4
    with pytest.raises(ConfigError, match=r"data.video_fps: 3 is not the dataset's 10 fps divided by a whole number "
                                          r"\(allowed: 10, 5, 3.33333, 2.5"):
        follow_datasets(resolve("fast-wam", [], root + ["data.video_fps=3"]))
    with pytest.raises(ConfigError, match=r"data.num_frames: 9 disagrees with data.horizon_s 1.6 \(= 17 at 10 fps\)"):
        follow_datasets(resolve("fast-wam", [], root + ["data.horizon_s=1.6", "data.num_frames=9"]))
    assert main(["check", "--preset", "fast-wam", "--set", root[0], "--set", "data.video_fps=3"]) == 2
    assert "data.video_fps: 3 is not" in capsys.readouterr().err
    assert main(["data", "inspect", str(other), "--horizon-s", "3.2"]) == 0
    out = capsys.readouterr().out
    assert "chunks of 32 actions = 3.2 s at 10 fps, video every 4 frames" in out
    data = yaml.safe_load(out[out.index("data:"):])["data"]
    assert data["horizon_s"] == 3.2 and "num_frames" not in data and data["video_stride"] == 4
