"""Tiny real models and batches for model tests."""

import torch

from wamkit.testing.models import TINY, tiny_model  # noqa: F401  (shared with benchmarks/)
from wamkit.testing.models import model_batch as tiny_batch  # noqa: F401


# ---------------------------------------------------------------- MT-WAM with stand-in teachers
import contextlib
from typing import Literal

from pydantic import Field

import wamkit
from wamkit.core.interfaces import ComponentConfig, Teacher


class GridMeans(Teacher):
    """Stand-in teacher for model tests: per grid cell, the mean colour change from frame 0
    (as 'tracks', x/y = R/G change) and the mean colour of each future frame (as 'features')."""

    name = "grid-means"

    class Config(ComponentConfig):
        type: Literal["grid-means"] = Field(default="grid-means", description="test teacher")
        grid: tuple[int, int] = Field(default=(4, 4), description="cells")

    def __init__(self, config, ctx=None):
        super().__init__()
        self.config = config

    @property
    def outputs(self):
        g = self.config.grid[0] * self.config.grid[1]
        return {"tracks": (2, g, 2), "visible": (2, g), "features": (2, g, 3)}

    def extract(self, frames):
        cells = torch.nn.functional.adaptive_avg_pool2d(frames.flatten(0, 1), self.config.grid)
        cells = cells.reshape(frames.shape[0], frames.shape[1], 3, -1).transpose(2, 3)  # [B, 1+P, G, 3]
        delta = cells[:, 1:] - cells[:, :1]
        return {"tracks": delta[..., :2], "visible": delta.abs().sum(-1) < 10, "features": cells[:, 1:]}


class StandInTeachers:
    @staticmethod
    @wamkit.hookimpl
    def register_teachers(register):
        register(GridMeans)


MTWAM = ["model.branch={type: dual-stream}",
         "model.teachers={tracker: {type: grid-means}}",
         "model.targets.motion={type: motion, teacher: tracker, grid: [4, 4]}",
         "model.targets.features={type: visual-features, teacher: tracker, grid: [4, 4], dim: 3}"]


@contextlib.contextmanager
def stand_in_registry():
    from wamkit.core.registry import load_registry, using_registry

    with using_registry(load_registry(extra=(StandInTeachers,))) as reg:
        yield reg


def stream_batch(model, batch, seed=0):
    """Add motion / feature targets of the right shapes to a tiny batch."""
    g = model.asm.geometry
    gen = torch.Generator().manual_seed(seed)
    b = batch["latents"].shape[0]
    p = max(1, g.future_frames)
    return {**batch, "motion.tracks": torch.randn(b, g.cameras, p, 16, 2, generator=gen),
            "motion.visible": torch.rand(b, g.cameras, p, 16, generator=gen) > 0.2,
            "feature.targets": torch.randn(b, g.cameras, p, 16, 3, generator=gen)}


FIXED_THREADS = torch.get_num_threads()  # tests compare runs bit for bit: no adaptive threads


def run_overlay(tmp_path, dataset, model=None, **train):
    """A YAML overlay (path) that trains the tiny size on ``dataset`` (32×32, 9-frame windows)."""
    import yaml

    cfg = {"model": {"size": "tiny", "dims": {"text_dim": 384}, **(model or {})},
           "data": {"datasets": [{"root": str(dataset), "repo_id": "test/tiny"}], "image_size": [32, 32],
                    "num_frames": 9, "video_stride": 2},
           "train": {"steps": 6, "batch_size": 4, "save_every": 3, "log_every": 3, "num_workers": 0,
                     "threads": FIXED_THREADS, "run_dir": str(tmp_path / "runs"), **train}}
    path = tmp_path / f"cfg-{len(list(tmp_path.glob('cfg-*')))}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path
