"""Data and training sections of the config (component-independent settings)."""

from __future__ import annotations

from typing import Annotated, Literal, Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from wamkit.core.config.paths import LocalPath
from wamkit.core.runs import RUN_NAME


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class DatasetSpec(_Section):
    """One LeRobot dataset (v3.0) on local disk: a folder, or a repo id found in lerobot's caches."""

    root: Optional[LocalPath] = Field(default=None, description=(
        "Local folder of the dataset (holds meta/info.json; `~` and $VARS expanded). null: the dataset `repo_id` "
        "names, found where lerobot keeps it ($HF_LEROBOT_HOME/<repo_id>, lerobot's Hub cache, the HF hub "
        "cache; never downloaded), and that folder is written into the run's config."))
    repo_id: str = Field(default="local/dataset", description="The dataset's LeRobot repo id (a label when `root` is given).")

    @model_validator(mode="after")
    def _find(self) -> "DatasetSpec":
        if self.root is None:
            from wamkit.core.hub_cache import cached_dataset

            found, looked = cached_dataset(self.repo_id)
            if found is None:
                raise ValueError(
                    f"no root given, and {self.repo_id!r} is in none of lerobot's caches (looked in "
                    f"{', '.join(map(str, looked))}); fetch it once where the Hub is reachable (`hf download "
                    f"{self.repo_id} --repo-type dataset`) or set root to its folder")
            self.root = str(found)
        return self


class DemoConfig(_Section):
    """The embedded Meta-World demo dataset, built (once) when `data.datasets` is empty."""

    tasks: list[str] = Field(
        default_factory=lambda: ["reach-v3", "push-v3", "button-press-topdown-v3", "drawer-open-v3", "door-open-v3"],
        description="Meta-World v3 tasks whose scripted experts are rolled out.")
    episodes: int = Field(default=10, gt=0, description="Successful episodes per task.")
    seed: int = Field(default=0, description="Seed of the rollouts (the build is deterministic under it).")
    image_size: tuple[int, int] = Field(default=(64, 64), description="Rendered (height, width) per camera.")
    depth: bool = Field(default=False, description="Also render a depth image per camera (for depth targets).")


class AugmentConfig(_Section):
    """Training-time image augmentation (torchvision v2): one draw per clip and camera, so the
    future frames stay consistent with the reference. Evaluation never augments."""

    shift: int = Field(default=0, ge=0, description=(
        "Random shift in pixels: pad each camera's frames by `shift` (edge pixels) and crop back to the "
        "image size at a random place (DrQ's shift; 0: off)."))
    brightness: float = Field(default=0.0, ge=0, description="Colour jitter: brightness factor drawn from [1 − b, 1 + b].")
    contrast: float = Field(default=0.0, ge=0, description="Colour jitter: contrast factor drawn from [1 − c, 1 + c].")
    saturation: float = Field(default=0.0, ge=0, description="Colour jitter: saturation factor drawn from [1 − s, 1 + s].")
    hue: float = Field(default=0.0, ge=0, le=0.5, description="Colour jitter: hue shift drawn from [−h, h] (at most 0.5).")

    @property
    def active(self) -> bool:
        return bool(self.shift or self.brightness or self.contrast or self.saturation or self.hue)


class DataConfig(_Section):
    """Where training windows come from and how they are cut."""

    datasets: list[DatasetSpec] = Field(
        default_factory=list, description="LeRobot datasets to concatenate (same fps); empty: the embedded demo.")
    demo: DemoConfig = Field(default_factory=DemoConfig, description="The embedded demo dataset used when `datasets` is empty.")
    cameras: list[str] = Field(default_factory=lambda: ["corner", "gripper"], description="Camera keys (`observation.images.<key>`), laid side by side.")
    depth: bool = Field(default=False, description="Also load `observation.depth.<camera>` (metres) for depth teachers; "
                                                  "the demo dataset is then built with depth.")
    state_key: str = Field(default="observation.state", description="Proprio state feature.")
    action_key: str = Field(default="action", description="Action feature.")
    image_size: tuple[int, int] = Field(default=(64, 64), description="Per-camera (height, width) after resizing, in pixels.")
    resize: Literal["pad", "crop", "stretch"] = Field(
        default="pad", description="How a camera of another aspect ratio than `image_size` is fitted: `pad` (scaled to "
                                   "fit, black borders), `crop` (scaled to cover, centre crop) or `stretch` (aspect "
                                   "ratio ignored). A camera already of `image_size` is unchanged.")
    num_frames: int = Field(default=17, gt=1, description="Raw frames per window: the current frame plus the action horizon.")
    video_stride: int = Field(default=4, gt=0, description="Future frames are subsampled every `video_stride` raw frames for the video latents.")
    horizon_s: Optional[float] = Field(default=None, gt=0, description=(
        "Action horizon in seconds. Set, it fixes `num_frames` at the dataset's fps: the nearest horizon that "
        "fills whole latent frames (a multiple of `video_stride` x the codec's temporal factor, at least one), "
        "written into the run's config. null: `num_frames` as given."))
    video_fps: Optional[float] = Field(default=None, gt=0, description=(
        "Frame rate of the future video frames the world model predicts. Set, it fixes `video_stride` = "
        "dataset fps / `video_fps` (a whole number). null: `video_stride` as given."))
    action_dim: int = Field(default=4, gt=0, description="Action width A (checked against the dataset when it is opened).")
    proprio_dim: int = Field(default=4, gt=0, description="Proprio state width (checked against the dataset when it is opened).")
    cache_teachers: bool = Field(default=True, description="Cache each window's teacher targets on disk (teachers are frozen).")
    cache_latents: Optional[bool] = Field(default=None, description=(
        "Cache each window's latents on disk. null: as the codec says (`conv-vae` and the Wan VAE cache; the "
        "exact space-to-depth codec, cheaper to run than to read, does not)."))
    frame_cache: Literal["auto", "always", "never"] = Field(default="auto", description=(
        "Decode each camera video once into a uint8 file in the cache and read windows from it (bit-identical "
        "to LeRobot's own reads, ~10x faster; not with depth). auto: when a dataset's frames take at most 4 GiB; "
        "always: whatever their size; never: every window through LeRobotDataset."))
    augment: AugmentConfig = Field(default_factory=AugmentConfig, description=(
        "Training-time image augmentation of the windows' frames (random shift, colour jitter); the teachers "
        "see the frames unaugmented, and latents are then not cached (each step sees another view)."))
    normalization: Literal["minmax", "zscore"] = Field(default="minmax", description="Action/state normalisation: min/max to [-1, 1] or z-score.")
    prompt_template: str = Field(
        max_length=2000, default="A video recorded from a robot's point of view executing the following instruction: {task}",
        description="Template that turns the task string into the text prompt.")

    @field_validator("prompt_template")
    @classmethod
    def _template(cls, v: str) -> str:
        try:
            v.format(task="a task")
        except (KeyError, IndexError) as exc:
            raise ValueError(f"unknown placeholder {{{exc.args[0]}}} in {v!r} (allowed: {{task}}; write {{{{ or }}}} "
                             f"for a literal brace)") from None
        except ValueError as exc:
            raise ValueError(f"{v!r} is not a format string ({exc}; allowed placeholder: {{task}})") from None
        return v

    @model_validator(mode="after")
    def _augment(self) -> "DataConfig":
        a = self.augment
        if a.active and self.cache_latents:
            raise ValueError("cache_latents: true keeps one encoding of each window, but augment draws another view "
                             "every step; set cache_latents to false or leave it unset (then augmented runs do not "
                             "cache latents)")
        if a.shift and 2 * a.shift >= min(self.image_size):
            raise ValueError(f"augment.shift: {a.shift} px must be less than half the image size "
                             f"{tuple(self.image_size)}")
        return self

    @model_validator(mode="after")
    def _window(self) -> "DataConfig":
        if self.horizon_s is not None and "num_frames" not in self.model_fields_set:
            return self  # num_frames follows the seconds (plan.follow_seconds checks the result)
        if (self.num_frames - 1) % self.video_stride:
            raise ValueError(
                f"num_frames - 1 ({self.num_frames - 1}) must be a multiple of video_stride ({self.video_stride})"
            )
        return self

    @property
    def action_horizon(self) -> int:
        return self.num_frames - 1


class TrainConfig(_Section):
    """Optimiser, schedule and run bookkeeping."""

    steps: int = Field(default=800, gt=0, le=10**9, description="Optimiser steps.")
    batch_size: int = Field(default=16, gt=0, le=1 << 16, description="Samples per step per process (before accumulation).")
    grad_accum: int = Field(default=1, gt=0, le=1 << 12, description="Micro-batches accumulated per optimiser step.")
    lr: float = Field(default=1e-4, gt=0, le=1, description="Peak learning rate (AdamW).")
    betas: tuple[Annotated[float, Field(ge=0, lt=1)], Annotated[float, Field(ge=0, lt=1)]] = Field(
        default=(0.9, 0.95), description="AdamW betas, each in [0, 1).")
    weight_decay: float = Field(default=0.01, ge=0, le=10, description="AdamW weight decay.")
    warmup_frac: float = Field(default=0.05, ge=0, lt=1, description="Fraction of steps of linear warmup.")
    min_lr_frac: float = Field(default=0.01, ge=0, le=1, description="Cosine floor as a fraction of the peak lr.")
    grad_clip: float = Field(default=1.0, gt=0, le=1e12, description=(
        "Gradient-norm clipping threshold (a large value such as 1e9 turns clipping off)."))
    precision: Literal["auto", "fp32", "bf16"] = Field(
        default="auto", description="Autocast precision; auto: bf16 on a CUDA device that supports it, else fp32.")
    parallel: Literal["ddp", "fsdp"] = Field(
        default="ddp", description="Data-parallel strategy under torchrun: DDP (replicated), or FSDP (parameters, "
                                   "gradients and optimizer state sharded per transformer block; for the paper size).")
    device: Literal["auto", "cpu", "cuda"] = Field(default="auto", description="Training device; auto: CUDA when available.")
    seed: int = Field(default=0, ge=-(2**63), lt=2**63, description="Seed for model init, data order and noise.")
    log_every: int = Field(default=50, gt=0, le=10**9, description="Steps between log lines.")
    save_every: int = Field(default=200, gt=0, le=10**9, description="Steps between checkpoints (and one at the end).")
    keep_checkpoints: int = Field(default=3, gt=0, le=10**4, description="Checkpoints kept on disk (the newest ones).")
    num_workers: Optional[int] = Field(default=None, ge=0, le=256, description=(
        "DataLoader worker processes. null: chosen from the cores the run gets and its length "
        "(none on 2 cores or for runs under 100 steps, where start-up and contention cost more than they "
        "save; else up to 4, or up to cores - 1 beside a GPU); the count in use is in every metrics row."))
    activation_checkpointing: bool = Field(default=False, description=(
        "Keep only each joint layer's inputs in the forward pass and run the layer again in the backward "
        "(less activation memory for about a third more compute; for the paper size)."))
    compile: bool = Field(default=False, description=(
        "Compile the model's transformer blocks with torch.compile (inductor; a C++ compiler on the CPU, triton "
        "on CUDA). Costs 20-60 s before the first step at the CPU default and pays off on long runs; losses match "
        "eager within float tolerance."))
    threads: int = Field(default=0, ge=0, le=4096, description=(
        "Torch intra-op threads of the trainer. 0: adaptive — at most the cores this process may use (affinity, "
        "cgroup quota), halved while other processes keep its threads waiting for a CPU and restored when they "
        "stop (changes float summation order; set a number for bit-exact reruns)."))
    run_dir: LocalPath = Field(default="runs", description="Parent folder of run directories (`~` and $VARS expanded).")
    name: Optional[str] = Field(default=None, description=(
        "Run name (one folder under run_dir: letters, digits, '.', '_', '-'); default: the preset name."))
    tensorboard: bool = Field(default=False, description="Also log scalars to TensorBoard (<run>/tensorboard; `tensorboard --logdir runs`).")
    wandb: bool = Field(default=False, description="Also log scalars to Weights & Biases (needs wandb; offline here).")

    @field_validator("name")
    @classmethod
    def _one_folder(cls, v: Optional[str]) -> Optional[str]:
        if v is not None and not RUN_NAME.fullmatch(v):
            raise ValueError(f"{v!r} is not one folder name (letters, digits, '.', '_', '-', not starting with '.'; "
                             f"no '/' or '..')")
        return v

