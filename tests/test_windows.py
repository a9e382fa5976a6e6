"""Training windows over real (tiny) LeRobot datasets written by the test."""

import json
import shutil

import pytest
import torch

from wamkit.core.config.presets import resolve
from wamkit.runtime.data.normalize import Normalizer, StatsError, compute_stats
from wamkit.runtime.data.windows import DatasetError, Source, WindowDataset
from wamkit.testing.datasets import write_tiny_dataset


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("ds") / "tiny")


def _cfg(*sets):
    return resolve("fast-wam", sets=["data.image_size=[32, 32]", "data.num_frames=9", *sets]).data


def test_window_shapes_and_layout(tiny):
    ds = WindowDataset(_cfg(), [Source(tiny, "test/tiny")])
    assert len(ds) == 24
    s = ds[0]
    assert s["video"].shape == (3, 3, 32, 64)          # 1 + 8/4 frames, two cameras side by side
    assert s["video"].min() >= -1 and s["video"].max() <= 1
    assert s["actions"].shape == (8, 4) and s["proprio"].shape == (4,)
    assert s["task"] == "task 0" and s["prompt"].endswith("instruction: task 0")
    assert ds.tasks() == ["task 0", "task 1"]


def test_padding_at_episode_end(tiny):
    ds = WindowDataset(_cfg(), [Source(tiny, "test/tiny")])
    last = ds[11]   # frame 11 of 12 in episode 0
    assert last["frame_index"] == 11 and last["episode_index"] == 0
    assert last["actions_is_pad"].tolist() == [False] + [True] * 7
    assert last["video_is_pad"].tolist() == [False, True, True]
    mid = ds[3]   # frames 3, 7, 11: the last one is the episode's last frame
    assert mid["actions_is_pad"].tolist() == [False] * 8 and mid["video_is_pad"].tolist() == [False] * 3
    assert ds[4]["video_is_pad"].tolist() == [False, False, True]
    # the next episode starts fresh: its first window is not padded and holds its own actions
    first = ds[12]
    raw = ds.normalizer.unnormalize("action", first["actions"])
    assert first["episode_index"] == 1 and torch.allclose(raw[:, 0], torch.arange(100, 108).float(), atol=1e-3)


def test_future_frames_are_strided(tiny):
    ds = WindowDataset(_cfg("data.cameras=[corner]"), [Source(tiny, "test/tiny")])
    s = ds[0]["video"]  # the square moves 2 px per frame: frames 0, 4, 8 → rows 0, 8, 16
    rows = [(s[0, k].max(-1).values > 0).nonzero()[0].item() for k in range(3)]
    assert rows[1] - rows[0] == 8 and rows[2] - rows[1] == 8


def test_normalisation_round_trip_and_ranges(tiny):
    ds = WindowDataset(_cfg(), [Source(tiny, "test/tiny")])
    st = ds.normalizer.stats["action"]
    assert st["min"] == [0.0] * 4 and st["max"] == [111.0] * 4 and st["count"] == 24
    x = torch.tensor([[0.0, 111.0, 55.5, 20.0]])
    y = ds.normalizer.normalize("action", x)
    assert torch.allclose(y[0, :3], torch.tensor([-1.0, 1.0, 0.0]))
    assert torch.allclose(ds.normalizer.unnormalize("action", y), x, atol=1e-4)
    z = Normalizer(ds.normalizer.stats, "zscore")
    assert torch.allclose(z.unnormalize("action", z.normalize("action", x)), x, atol=1e-4)


def test_flat_dimension_maps_to_midpoint():
    n = Normalizer({"a": compute_stats([torch.tensor([[1.0, 5.0], [3.0, 5.0]]).numpy()])})
    y = n.normalize("a", torch.tensor([[2.0, 5.0]]))
    assert y.tolist() == [[0.0, 0.0]]
    assert n.unnormalize("a", y).tolist() == [[2.0, 5.0]]  # the flat dimension comes back as its value


def test_stats_saved_and_checked(tmp_path, tiny):
    ds = WindowDataset(_cfg(), [Source(tiny, "test/tiny")])
    ds.normalizer.save(tmp_path / "stats.json")
    again = Normalizer.load(tmp_path / "stats.json")
    assert again.stats == ds.normalizer.stats
    with pytest.raises(StatsError, match="'action' statistics have width 4, the model expects 7"):
        again.check_dims({"action": 7})
    with pytest.raises(StatsError, match="no statistics for 'observation.wrist'"):
        again.check_dims({"observation.wrist": 3})
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(StatsError, match="bad.json: malformed"):
        Normalizer.load(tmp_path / "bad.json")
    with pytest.raises(StatsError, match="width 3, its statistics have 4"):
        again.normalize("action", torch.zeros(3))


def test_datasets_concatenate(tmp_path, tiny):
    other = write_tiny_dataset(tmp_path / "other", episodes=1, frames=10, repo_id="test/other", tasks=["other task"])
    ds = WindowDataset(_cfg(), [Source(tiny, "test/tiny"), Source(other, "test/other")])
    assert len(ds) == 34 and ds[30]["dataset_index"] == 1 and ds[30]["task"] == "other task"
    assert ds.normalizer.stats["action"]["count"] == 34
    assert ds.tasks() == ["task 0", "task 1", "other task"]


def test_mismatches_name_dataset_key_and_expected(tmp_path, tiny):
    with pytest.raises(DatasetError, match=r"no camera 'observation.images.wrist' \(data.cameras; the dataset has: "
                                           r"observation.images.corner, observation.images.gripper\)"):
        WindowDataset(_cfg("data.cameras=[wrist]"), [Source(tiny, "test/tiny")])
    with pytest.raises(DatasetError, match=r"'action' has shape \(4,\), expected \(7,\) \(data.action_dim\)"):
        WindowDataset(_cfg("data.action_dim=7"), [Source(tiny, "test/tiny")])
    fast = write_tiny_dataset(tmp_path / "fast", episodes=1, frames=8, fps=30, repo_id="test/fast")
    with pytest.raises(DatasetError, match="must share one fps"):
        WindowDataset(_cfg(), [Source(tiny, "test/tiny"), Source(fast, "test/fast")])


def test_missing_and_corrupt_datasets(tmp_path, tiny):
    with pytest.raises(DatasetError, match="no LeRobot dataset there"):
        WindowDataset(_cfg(), [Source(tmp_path / "nothing", "x/y")])
    broken = tmp_path / "broken"
    shutil.copytree(tiny, broken)
    (broken / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v3.0"}))
    with pytest.raises(DatasetError, match=r"dataset 'test/tiny' at .*broken: .*meta/info.json has no 'features' table"):
        WindowDataset(_cfg(), [Source(broken, "test/tiny")])


def test_the_frame_cache_serves_lerobots_own_windows_bit_for_bit(tiny, tmp_path, monkeypatch):
    """``data.frame_cache``: every window (pads at both episode ends included) equals what
    LeRobotDataset returns; a damaged cache file is decoded again; workers get no frames pickled."""
    import pickle

    monkeypatch.setenv("WAMKIT_CACHE", str(tmp_path / "cache"))
    fast = WindowDataset(_cfg("data.frame_cache=always"), [Source(tiny, "test/tiny")])
    slow = WindowDataset(_cfg("data.frame_cache=never"), [Source(tiny, "test/tiny")])
    assert fast.fast[0] is not None and slow.fast[0] is None
    assert fast.normalizer.stats == slow.normalizer.stats
    assert (fast.window_episodes() == slow.window_episodes()).all()
    for i in range(len(slow)):
        a, b = fast[i], slow[i]
        assert a.keys() == b.keys()
        for k in b:
            if isinstance(b[k], torch.Tensor):
                assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), (i, k)
            else:
                assert a[k] == b[k], (i, k)
    assert len(pickle.dumps(fast)) < len(pickle.dumps(slow)) + 100_000  # the frames stay in their file
    for dtype in ("float64", "int32", "bool"):  # other column types: LeRobot's own tensors (float32, int64, bool)
        other = write_tiny_dataset(tmp_path / dtype, episodes=2, frames=7, extra={"observation.extra": 3},
                                   extra_dtype=dtype)
        f2 = WindowDataset(_cfg("data.frame_cache=always"), [Source(other, "test/tiny")])
        raw = f2.datasets[0]
        for i in range(len(raw)):
            a, b = f2.fast[0][i], raw[i]
            for k in a:
                assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]) if isinstance(b[k], torch.Tensor) \
                    else a[k] == b[k], (dtype, i, k)
    store = next(iter(fast.fast[0].stores.values()))
    raw = bytearray(store.path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    store.path.chmod(0o644)
    store.path.write_bytes(bytes(raw))
    again = WindowDataset(_cfg("data.frame_cache=always"), [Source(tiny, "test/tiny")])
    assert all(torch.equal(again[i]["video"], slow[i]["video"]) for i in range(len(slow)))
