"""benchmarks/shift_probe.py: the same states under every render-only cell, the shift measured
against the clean pass, on the real Meta-World simulator."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("metaworld")

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("shift_probe", ROOT / "benchmarks" / "shift_probe.py")
shift_probe = importlib.util.module_from_spec(spec)
spec.loader.exec_module(shift_probe)

TASK = "reach-v3"


class PixelPolicy:
    """Reads the corner camera: its action is the image's mean colour (and a constant)."""

    name = "pixels"
    cameras = ["corner"]
    image_size = (32, 32)

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        img = np.asarray(obs["observation.images.corner"], dtype=np.float64) / 255.0
        return np.array([*img.mean(axis=(0, 1)), 0.5])


class Expert:
    """The scripted expert, which reads the state only (its actions cannot move under a render shift)."""

    name = "expert"
    cameras = ["corner"]
    image_size = (32, 32)

    def __init__(self) -> None:
        from wamkit.runtime.eval.envs import MetaWorldExpert

        self.e = MetaWorldExpert(TASK)

    def reset(self) -> None:
        pass

    def act(self, obs) -> np.ndarray:
        return self.e.act(obs)


def test_render_cells_keep_the_states_and_move_only_pixel_readers():
    cells = ["noise-3", "lighting-3", "language-3", "blank"]
    res = shift_probe.probe("metaworld", {"pixels": PixelPolicy(), "expert": Expert()}, [TASK], 1, 0, cells,
                            max_steps=12, log=lambda m: None)
    assert all(res["same_states"].values()), res["state_drift"]
    px, ex = res["policies"]["pixels"], res["policies"]["expert"]
    assert px["noise-3"]["shift"] > 1e-3 and px["lighting-3"]["shift"] > 1e-3  # the images changed
    assert px["blank"]["shift"] > px["noise-3"]["shift"]  # black images: the largest change for a pixel reader
    assert px["language-3"]["shift"] == 0.0  # the instruction is not in the image
    assert px["floor"]["shift"] == 0.0  # a policy without noise has no spread of its own
    for cell in ["floor", *cells]:  # the expert acts on the states, which are the clean run's
        assert ex[cell]["shift"] == 0.0 and ex[cell]["error"] == 0.0
    assert "shift" in shift_probe.markdown(res)


def test_a_state_cell_is_reported_off_the_clean_states():
    res = shift_probe.probe("metaworld", {"expert": Expert()}, [TASK], 1, 0, ["robot_init-3"], max_steps=4,
                            log=lambda m: None)
    assert res["same_states"]["clean"] and not res["same_states"]["robot_init-3"]


def test_the_command_refuses_state_cells(capsys):
    with pytest.raises(SystemExit) as e:
        shift_probe.main(["x=y", "--cells", "layout-3"])
    assert e.value.code == 2 and "render-only" in capsys.readouterr().err
