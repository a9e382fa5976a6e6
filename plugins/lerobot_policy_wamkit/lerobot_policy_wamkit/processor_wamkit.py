"""lerobot processor pipelines for a wamkit policy.

Preprocessor: rename (lerobot's, empty map) → add batch dim → device → :class:`WamkitNormalizeState`;
postprocessor: :class:`WamkitUnnormalizeAction` → device (cpu). The two wamkit steps apply the
run's own :class:`wamkit.runtime.data.normalize.Normalizer` (min-max or z-score, clamped, flat
dimensions handled as in training), so a lerobot rollout computes exactly what
``wamkit.load_policy`` does. Their statistics are the steps' state: lerobot saves them as
``policy_preprocessor_step_3_wamkit_normalize_state.safetensors`` (float64, exact) and loads
them back through :meth:`load_state_dict`.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.configs.types import PipelineFeatureType, PolicyFeature
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    ObservationProcessorStep,
    PolicyActionProcessorStep,
    ProcessorStepRegistry,
    RenameObservationsProcessorStep,
)
from lerobot.processor.factory import make_policy_processor_pipelines

from wamkit.interop import Normalizer

STATS = ("min", "max", "mean", "std")


class _WamkitStats:
    """One key's wamkit statistics as processor config (key, mode) + state (tensors)."""

    def _setup(self, stats_key: str, mode: str, stats: dict[str, list[float]] | None) -> None:
        self.stats_key, self.mode = stats_key, mode
        self.normalizer = Normalizer({stats_key: stats}, mode) if stats is not None else None

    def _norm(self) -> Normalizer:
        if self.normalizer is None:
            raise RuntimeError(f"{type(self).__name__}: no statistics for {self.stats_key!r} loaded "
                               "(the pretrained folder lacks this step's .safetensors state)")
        return self.normalizer

    def state_dict(self) -> dict[str, torch.Tensor]:
        st = self._norm().stats[self.stats_key]
        return {s: torch.tensor(st[s], dtype=torch.float64) for s in STATS if s in st}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        self.normalizer = Normalizer({self.stats_key: {k: v.tolist() for k, v in state.items()}}, self.mode)

    def transform_features(self, features: dict[PipelineFeatureType, dict[str, PolicyFeature]]):
        return features


@ProcessorStepRegistry.register("wamkit_normalize_state")
class WamkitNormalizeState(_WamkitStats, ObservationProcessorStep):
    """``observation.state`` (dataset units) → the run's normalised proprio."""

    def __init__(self, stats_key: str = "observation.state", mode: str = "minmax",
                 batch_key: str = "observation.state", stats: dict[str, list[float]] | None = None) -> None:
        self._setup(stats_key, mode, stats)
        self.batch_key = batch_key

    def get_config(self) -> dict[str, Any]:
        return {"stats_key": self.stats_key, "mode": self.mode, "batch_key": self.batch_key}

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if self.batch_key not in observation:
            raise KeyError(f"wamkit_normalize_state: the observation has no {self.batch_key!r} "
                           f"(have: {', '.join(sorted(observation))})")
        out = dict(observation)
        out[self.batch_key] = self._norm().normalize(self.stats_key, observation[self.batch_key].to(torch.float32))
        return out


@ProcessorStepRegistry.register("wamkit_unnormalize_action")
class WamkitUnnormalizeAction(_WamkitStats, PolicyActionProcessorStep):
    """The policy's normalised action ``[B, A]`` → dataset units."""

    def __init__(self, stats_key: str = "action", mode: str = "minmax",
                 stats: dict[str, list[float]] | None = None) -> None:
        self._setup(stats_key, mode, stats)

    def get_config(self) -> dict[str, Any]:
        return {"stats_key": self.stats_key, "mode": self.mode}

    def action(self, action: torch.Tensor) -> torch.Tensor:
        return self._norm().unnormalize(self.stats_key, action)


def make_wamkit_pre_post_processors(config, dataset_stats: Any = None, normalizer: Normalizer | None = None,
                                    state_key: str = "observation.state", action_key: str = "action"):
    """(preprocessor, postprocessor) of a wamkit policy. ``normalizer``: the run's statistics (what
    ``wamkit export`` passes); without it the wamkit steps wait for :meth:`load_state_dict`
    (lerobot's ``from_pretrained`` path). ``dataset_stats`` (lerobot's statistics) is not used:
    the run normalises with the statistics it was trained with."""
    mode = normalizer.mode if normalizer is not None else "minmax"

    def stats(key: str):
        return normalizer.stats[key] if normalizer is not None else None

    pre = [RenameObservationsProcessorStep(rename_map={}), AddBatchDimensionProcessorStep(),
           DeviceProcessorStep(device=config.device),
           WamkitNormalizeState(state_key, mode, "observation.state", stats(state_key))]
    post = [WamkitUnnormalizeAction(action_key, mode, stats(action_key)), DeviceProcessorStep(device="cpu")]
    return make_policy_processor_pipelines(input_steps=pre, output_steps=post)
