"""``WamkitConfig``: the lerobot config of a wamkit policy (inference knobs and the features).

The model itself (architecture, codec, text encoder, geometry) is the wamkit run config,
``config.yaml`` beside ``config.json`` in the pretrained folder; this class holds only what a
lerobot tool reads or may override on the command line (``--policy.n_action_steps=4``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.optim.optimizers import AdamWConfig


@PreTrainedConfig.register_subclass("wamkit")
@dataclass
class WamkitConfig(PreTrainedConfig):
    """A wamkit World Action Model (Fast-WAM / MT-WAM) served through lerobot.

    Args:
        chunk_size: the run's action horizon (actions per predicted chunk); checked at load.
        n_action_steps: actions executed from each chunk before the next one is predicted
            (wamkit's ``replan``), 1..chunk_size.
        denoise_steps: Euler steps of the action expert per chunk.
        compile: the compiled fast path (``torch.compile`` of the transformer blocks).
        run_name: the wamkit run's name (informational).
        camera_keys: batch key of each camera that is not ``observation.images.<camera>`` (``wamkit
            export --rename top=observation.image``: the key lerobot's env gives that camera).
    """

    chunk_size: int = 16
    n_action_steps: int = 8
    denoise_steps: int = 10
    compile: bool = False
    run_name: str = ""
    camera_keys: dict[str, str] = field(default_factory=dict)
    push_to_hub: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(f"policy.n_action_steps={self.n_action_steps}: must be between 1 and "
                             f"policy.chunk_size={self.chunk_size}")
        if self.denoise_steps < 1:
            raise ValueError(f"policy.denoise_steps={self.denoise_steps}: must be at least 1")

    def camera_key(self, camera: str) -> str:
        """The batch key that carries ``camera``'s images."""
        return self.camera_keys.get(camera, f"observation.images.{camera}")

    @property
    def observation_delta_indices(self) -> None:  # one observation frame per step
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        # The interface asks for one; wamkit models train with `wamkit train` (see WamkitPolicy.forward).
        return AdamWConfig(lr=1e-4, weight_decay=0.01)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if not self.image_features:
            raise ValueError("policy.input_features: a wamkit policy needs its cameras as "
                             "observation.images.<camera> VISUAL features")
        if self.robot_state_feature is None:
            raise ValueError("policy.input_features: a wamkit policy needs observation.state (STATE)")
        if self.action_feature is None:
            raise ValueError("policy.output_features: a wamkit policy needs an ACTION feature")
