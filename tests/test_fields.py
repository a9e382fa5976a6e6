"""Batch fields that plugins add (``data.fields``): the future-proprio target of the plugin guide
trains end to end on a real dataset, a target whose fields nothing produces fails at ``check``,
and the declared core fields are exactly what the pipeline and the model put in a batch."""

from __future__ import annotations

from typing import Literal

import pytest
import torch
from model_helpers import run_overlay
from pydantic import Field

from wamkit.api import ComponentConfig, ConfigError, PredictionTarget, TargetConfig, TargetOutput, hookimpl
from wamkit.core.config.presets import resolve
from wamkit.core.plan import DATA_FIELDS, MODEL_FIELDS, geometry, plan
from wamkit.runtime.train.pipeline import BatchEncoder, collate, open_dataset
from wamkit.testing.datasets import write_tiny_dataset

PROPRIO = {"targets": {"proprio": {"type": "future-proprio", "weight": 0.1}}}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("fields") / "tiny", episodes=2, frames=14)


def _cfg(tmp_path, dataset, fields=True, **train):
    overlay = run_overlay(tmp_path, dataset, PROPRIO, steps=2, batch_size=2, save_every=2, log_every=1, **train)
    sets = ["data.fields.proprio.type=future-state"] if fields else []
    return resolve("fast-wam", [overlay], sets)


def test_a_target_whose_fields_nothing_produces_fails_at_check(tmp_path, dataset):
    cfg = _cfg(tmp_path, dataset, fields=False)
    with pytest.raises(ConfigError) as err:
        plan(cfg, encoders=False)
    assert err.value.lines == [
        "model.targets.proprio: needs batch field 'proprio.future', which nothing produces (add a field producer "
        "under data.fields; registered: future-state)",
        "model.targets.proprio: needs batch field 'proprio.future_valid', which nothing produces (add a field "
        "producer under data.fields; registered: future-state)"]


def test_a_producer_of_another_shape_than_the_target_needs_fails_at_check(tmp_path, dataset, temp_plugin):
    """The producer declares the state at 8 points per window, the target reads one state of
    proprio_dim: ``plan()`` (so ``wamkit check``) names both paths before anything trains."""
    from wamkit.components.fields import FutureState

    class EightPoints(FutureState):
        name = "eight-points"

        class Config(FutureState.Config):
            type: Literal["eight-points"] = Field(default="eight-points", description="8 states per window")

        def fields(self):
            return {**super().fields(), self.config.field: (8, self.ctx.geometry.proprio_dim)}

    class Plugin:
        @staticmethod
        @hookimpl
        def register_field_producers(register):
            register(EightPoints)

    temp_plugin(Plugin)
    overlay = run_overlay(tmp_path, dataset, PROPRIO, steps=2, batch_size=2)
    cfg = resolve("fast-wam", [overlay], ["data.fields.proprio.type=eight-points"])
    with pytest.raises(ConfigError) as err:
        plan(cfg, encoders=False)
    d = cfg.data.proprio_dim
    assert err.value.lines == [f"model.targets.proprio: needs 'proprio.future' of shape ({d},) per sample, "
                               f"data.fields.proprio produces (8, {d})"]


def test_future_state_reads_the_state_after_the_chunk(tmp_path, dataset):
    cfg = _cfg(tmp_path, dataset)
    ds, _ = open_dataset(cfg, log=lambda m: None, producers=plan(cfg).producers)
    ha = geometry(cfg).action_horizon
    for i in (0, 3, 6, 13):  # the tiny dataset's state is the frame index; episodes of 14 frames
        item = ds[i]
        t = item["frame_index"]
        want = ds.normalizer.normalize("observation.state", torch.full((4,), float(min(t + ha, 13))))
        assert torch.allclose(item["proprio.future"], want)
        assert bool(item["proprio.future_valid"]) == (t + ha <= 13)
        assert torch.allclose(item["proprio"], ds.normalizer.normalize("observation.state", torch.full((4,), float(t))))


def test_the_proprio_target_trains_end_to_end(tmp_path, dataset):
    from wamkit.runtime.train.plot import read_metrics
    from wamkit.runtime.train.trainer import Trainer

    cfg = _cfg(tmp_path, dataset)
    Trainer(cfg, tmp_path / "runs" / "proprio", log=lambda m: None).train()
    rows = read_metrics(tmp_path / "runs" / "proprio")
    assert len(rows) == 2 and all(r["loss/proprio"] > 0 for r in rows)


def test_declared_core_fields_are_what_a_batch_holds(tmp_path, dataset, temp_plugin):
    seen: list[set[str]] = []

    class Spy(PredictionTarget):
        """Records the batch keys the model hands to the targets."""

        name = "spy"
        carrier = "action"

        class Config(TargetConfig):
            type: Literal["spy"] = Field(default="spy", description="spy")

        def head(self):
            return None

        def loss(self, prediction, batch):
            seen.append(set(batch))
            return TargetOutput(prediction.float().mean() * 0)

        def example(self, batch_size, generator):
            return torch.randn(batch_size, 1, requires_grad=True), {}

    class Plugin:
        @staticmethod
        @hookimpl
        def register_targets(register):
            register(Spy)

    temp_plugin(Plugin)
    cfg = resolve("fast-wam", [run_overlay(tmp_path, dataset, {"targets": {**PROPRIO["targets"], "spy": {"type": "spy"}}})],
                  ["data.fields.proprio.type=future-state"])
    p = plan(cfg)
    ds, sources = open_dataset(cfg, log=lambda m: None, producers=p.producers)
    enc = BatchEncoder(cfg, torch.device("cpu"), p)
    batch = enc(collate([ds[0], ds[1]]), sources)
    assert set(batch) == set(DATA_FIELDS) | {"proprio.future", "proprio.future_valid"}
    from wamkit.runtime.wam import WorldActionModel

    WorldActionModel(cfg, plan=p).losses(batch)
    assert set(MODEL_FIELDS) <= seen[-1] and set(batch) <= seen[-1]
    assert set(p.fields) == set(DATA_FIELDS) | set(MODEL_FIELDS) | {"proprio.future", "proprio.future_valid"}


def test_a_producer_reads_another_column_at_one_offset(tmp_path, temp_plugin):
    """The mechanism, not only future-state: a third-party producer reading a column the windows
    do not read, at a single offset, gets ``[1, D]`` and its pad flag."""
    from wamkit.api import FieldProducer

    class EnvAhead(FieldProducer):
        """The environment state 3 frames ahead, raw."""

        name = "env-ahead"

        class Config(ComponentConfig):
            type: Literal["env-ahead"] = Field(default="env-ahead", description="test producer")

        def columns(self):
            return {"observation.environment_state": [3]}

        def fields(self):
            return {"env.ahead": (2,), "env.ahead_valid": ()}

        def produce(self, window, normalize):
            return {"env.ahead": window["observation.environment_state"][0],
                    "env.ahead_valid": ~window["observation.environment_state_is_pad"][0]}

    class Plugin:
        @staticmethod
        @hookimpl
        def register_field_producers(register):
            register(EnvAhead)

    temp_plugin(Plugin)
    data = write_tiny_dataset(tmp_path / "env", episodes=1, frames=8, extra={"observation.environment_state": 2})
    cfg = resolve("fast-wam", [run_overlay(tmp_path, data)], ["data.fields.env.type=env-ahead"])
    ds, _ = open_dataset(cfg, log=lambda m: None, producers=plan(cfg, encoders=False).producers)
    for i in (0, 4, 7):
        item = ds[i]
        assert torch.equal(item["env.ahead"], torch.full((2,), 10.0 * min(i + 3, 7)))
        assert bool(item["env.ahead_valid"]) == (i + 3 <= 7)
