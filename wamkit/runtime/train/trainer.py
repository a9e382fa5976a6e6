"""`wamkit train`: the training loop.

Notable features:

* fused AdamW (β 0.9/0.95, wd 0.01), warmup over 5 % of the steps then cosine to 1 % of the
  peak, gradient clipping and accumulation, bf16 autocast where supported, ``train.compile``;
* the loss is Σ λ·L over every target; every parameter is optimised (frozen encoders live
  outside the model and its checkpoints);
* exact resume on CPU: data order and flow noise are pure functions of (seed, micro-batch),
  and optimizer, scheduler and RNG state are restored from the checkpoint;
* one log line per interval (total, one term per target, lr, steps/s, samples/s), a
  progress bar with ETA, ``metrics.jsonl``, optional TensorBoard / W&B, a loss PNG;
* a non-finite loss stops the run naming the step, the target and the last checkpoint;
* data-parallel through torch.distributed (``torchrun --nproc-per-node N -m wamkit train``):
  DDP, gloo on CPU / NCCL on GPU, rank-0-only logging and saving.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist

from wamkit.core.interfaces import FittedCodecConfig
from wamkit.core.weights import CheckpointError, read_shapes
from wamkit.runtime import compiled
from wamkit.runtime.data.normalize import Normalizer
from wamkit.runtime.locks import FolderInUse, FolderLock
from wamkit.runtime.threads import trainer_threads
from wamkit.runtime.procs import StopSignals, pause_point
from wamkit.runtime.train import checkpoint as ck
from wamkit.runtime.train.start import forget_failed_start, start_loader, used_folder
from wamkit.core.plan import follow_datasets, follow_geometry, plan as make_plan
from wamkit.core.schedule import warmup_cosine
from wamkit.runtime.train.pipeline import BatchEncoder, augment_streams, loader_workers, make_loader, open_dataset, sample_noise
from wamkit.runtime.wam import WorldActionModel


class TrainingError(RuntimeError):
    """Training stopped: a non-finite loss, a refused resume..."""


class RunRefused(TrainingError):
    """The run folder is not this run's to write: another live writer, or an earlier run's files."""


def lr_lambda(total: int, warmup_frac: float, min_frac: float):
    """The run's lr factor: :func:`wamkit.core.schedule.warmup_cosine` with ``warmup_frac`` of ``total`` steps of warmup."""
    return warmup_cosine(total, max(1, int(round(total * warmup_frac))) if warmup_frac > 0 else 0, min_frac)


def _device(cfg) -> torch.device:
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise RunRefused(f"train.device: 'cuda', but torch {torch.__version__} sees no CUDA device here; "
                         f"set train.device=auto (CUDA when there is one) or cpu")
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        rank = int(os.environ.get("LOCAL_RANK", 0))
        return torch.device("cuda", rank)
    return torch.device("cpu")


def _autocast(cfg, device: torch.device):
    bf16 = cfg.precision == "bf16" or (cfg.precision == "auto" and device.type == "cuda"
                                       and torch.cuda.is_bf16_supported())
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16)


class Trainer:
    def __init__(self, config: Any, run: Path, resume: bool = False, log=None, steps: int | None = None) -> None:
        self.cfg, self.run = config, Path(run)
        t = config.train
        self.world = int(os.environ.get("WORLD_SIZE", 1))
        self.rank = int(os.environ.get("RANK", 0))
        if self.world > 1 and not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() and t.device != "cpu" else "gloo")
        self.main = self.rank == 0
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.stopped_by = ""  # the signal that stopped train() early, after a checkpoint
        self.last_step_saved = -1
        self.step, self._fresh, self._before = 0, not resume, None
        self._lock = self._claim(resume) if self.main else None
        try:
            self._build(config, resume, steps)
        except BaseException:
            self._forget_failed_start()
            self.close()  # a run that never starts does not keep its folder
            raise

    def _build(self, config: Any, resume: bool, steps: int | None) -> None:
        t = config.train
        self.threads, self.governor, said = trainer_threads(t.threads)  # before a codec is fitted
        self.device = _device(t)
        self.workers = loader_workers(t, self.device.type)
        self._say(f"{said}; loader workers: {self.workers}"
                  f"{' (train.num_workers)' if t.num_workers is not None else ' (auto; train.num_workers)'}")
        if t.compile and (why := compiled.compiler_problem(self.device.type)):
            raise RunRefused(f"train.compile: true, but {why}; set train.compile=false")
        torch.manual_seed(t.seed)
        ckpt = None
        if resume:
            ckpt, why = ck.resume_point(self.run, self._say)  # the newest that verifies; a warning names the rest
            if ckpt is None:
                raise TrainingError(f"{self.run}: nothing to resume ({why})")
            try:  # the run's config.yaml must be what the checkpoint was trained with
                ck.check_resume(self.run, ckpt, ("train.steps",) if steps is not None else ())
            except CheckpointError as exc:
                raise RunRefused(str(exc)) from None
            if steps is not None:
                config = self._train_longer(config, steps, ckpt)
        elif steps is not None:
            raise RunRefused("--steps changes the length of a run being resumed; for a new run set train.steps")
        self.cfg, t = config, config.train
        normalizer = Normalizer.load(ckpt / "normalization.json") if ckpt else None
        # the one plan (every check, before anything is read or fitted): model and data are built from it
        config = follow_datasets(config)  # unset cameras, widths, size: the dataset's own, written in
        self.plan = make_plan(config, datasets=True)
        self.cfg = config = follow_geometry(config, self.plan.geometry)  # teacher horizons, written in
        self.dataset, self.sources = open_dataset(config, normalizer, self._say, self.plan.producers)
        self.normalizer = self.dataset.normalizer
        init = self._init_run(config) if not resume else None
        if not resume:
            self.cfg = config = self._fitted_codec(config, init)
        self.model = WorldActionModel(config, plan=self.plan)
        if init is not None:
            try:  # a wamkit run's world model, or a Fast-WAM checkpoint (no run folder)
                if init[0] is not None:
                    self.model.init_from_run(init[1])
                else:
                    self.model.init_from_fastwam(init[1])
            except CheckpointError as exc:  # names the file and every bad key
                raise TrainingError(f"model.init_from: {exc}" if init[0] is None else str(exc)) from None
            self._say(f"model.init_from: {'Fast-WAM experts' if init[0] is None else 'video expert'} from {init[1]}")
        self.model = self.model.to(self.device)
        self.encoder = BatchEncoder(config, self.device, self.plan)
        frozen = [n for n, p in self.model.named_parameters() if not p.requires_grad]
        if frozen:
            raise TrainingError(f"model parameters with requires_grad=False would be silently frozen: {frozen[:5]}")
        self.names = [n for n, _ in self.model.named_parameters()]
        state = ck.load_model_weights(ckpt, self.model, self.names) if ckpt is not None else None
        self.fsdp = self.world > 1 and t.parallel == "fsdp"
        self.ddp = self._wrap() if self.world > 1 else None
        if t.compile:
            self._say(f"train.compile: {compiled.compile_regions(self.model, self.device.type)} blocks (compiled at step 1)")
        params = list((self.ddp or self.model).parameters())  # fused AdamW: one kernel (FSDP's DTensors: foreach)
        self.opt = torch.optim.AdamW(params, lr=t.lr, betas=tuple(t.betas), weight_decay=t.weight_decay,
                                     **({"foreach": True} if self.fsdp else {"fused": True}))
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lr_lambda(t.steps, t.warmup_frac, t.min_lr_frac))
        self.step = 0
        if state is not None:
            self._load_optimizer(ck.optimizer_state(ckpt, state))
            self.sched.load_state_dict(state["scheduler"])
            ck.restore_rng(state)
            self.step = state["step"]
            self.last_step_saved = self.step
            if self.main:
                dropped = ck.trim_metrics(self.run / "metrics.jsonl", self.step)
                if dropped:
                    self._say(f"metrics.jsonl: {dropped} line(s) after step {self.step} or torn dropped "
                              f"(the resumed run writes them again)")
            self._say(f"resumed {self.run} at step {self.step} from {ckpt}")
        if self.main and not resume:
            self.run.mkdir(parents=True, exist_ok=True)
            ck.write_run_config(self.run, config)
            self.normalizer.save(self.run / "normalization.json")
        # what every checkpoint carries as its config (an edit of the run's file mid-run does not)
        self.config_text = (self.run / ck.CONFIG_FILE).read_text() if self.main else None
        self.last_ckpt = ckpt
        self.sinks = self._sinks() if self.main else []

    def _train_longer(self, config: Any, steps: int, ckpt: Path) -> Any:
        """``--steps N`` on resume: the run's config.yaml gets ``train.steps: N``, recorded in
        ``changes.jsonl`` (the learning-rate schedule follows the new length)."""
        done = ck.read_trainer_state(ckpt)["step"]
        if steps <= done:
            raise RunRefused(f"--steps {steps}: the run is at step {done} already; give more steps")
        self._say(f"train.steps: {config.train.steps} -> {steps} from step {done} "
                  f"(recorded in {self.run / 'changes.jsonl'})")
        return ck.extend_steps(self.run, config, steps, done)

    def _claim(self, resume: bool) -> FolderLock:
        """Hold the run folder's lock for the run's life; a fresh run also needs a folder that no
        earlier run has written to (one killed before its first checkpoint leaves files)."""
        try:
            lock = FolderLock(self.run, "wamkit train", self._say).acquire()
        except FolderInUse as exc:
            raise RunRefused(str(exc)) from None
        if not resume:
            left = [n for n in ("config.yaml", "metrics.jsonl", "checkpoints") if (self.run / n).exists()]
            if left:
                lock.release()
                raise RunRefused(used_folder(self.run, left))
            self._before = set(os.listdir(self.run)) if self.run.is_dir() else set()
        return lock

    def _forget_failed_start(self) -> None:
        if self.main and self._fresh and self.step == 0 and self.last_step_saved < 0:
            forget_failed_start(self.run, self._before)

    @staticmethod
    def _init_run(config: Any) -> tuple[Path | None, Path] | None:
        """``(run, checkpoint)`` that ``model.init_from`` names, ``(None, file)`` for a Fast-WAM
        checkpoint (the plan checked which it is), or None."""
        if not config.model.init_from:
            return None
        try:
            return ck.init_source(config.model.init_from)
        except CheckpointError as exc:
            raise TrainingError(f"model.init_from: {exc}") from None

    def _fitted_codec(self, config: Any, init: tuple[Path, Path] | None) -> Any:
        """A codec fitted on the data (``conv-vae``): its weights (fitted now or taken from the
        cache when ``weights: null``, or those of ``model.init_from``'s run, or the named file)
        are copied into the run folder, which the run's config then names."""
        from wamkit.runtime.codec_cache import ensure_codec

        if init is not None and init[0] is not None:
            config = self._codec_of_init_run(config, init[0])
        if self.world > 1 and not self.main:
            dist.barrier()  # rank 0 fits (or finds) the codec first
        resolved = ensure_codec(config, self.dataset, self._say)
        if self.world > 1 and self.main:
            dist.barrier()
        lc = resolved.model.latent_codec
        if not isinstance(lc, FittedCodecConfig) or lc.weights is None:
            return resolved
        src = Path(lc.weights)
        if not src.is_file():
            raise TrainingError(f"model.latent_codec.weights: {str(src)!r} does not exist")
        try:  # named as the user gave it, before the run's copy exists
            read_shapes([src])
        except CheckpointError as exc:
            raise TrainingError(f"model.latent_codec.weights: {exc}") from None
        dst = self.run / ck.CODEC_FILE
        if src.resolve() == dst.resolve():
            return resolved
        if self.main:
            self.run.mkdir(parents=True, exist_ok=True)
            tmp = dst.with_name(f".{dst.name}.tmp{os.getpid()}")
            shutil.copyfile(src, tmp)
            os.replace(tmp, dst)
        if self.world > 1:
            dist.barrier()  # the copy is in place before any rank loads it
        data = resolved.model_dump(mode="json")
        data["model"]["latent_codec"]["weights"] = str(dst.resolve())
        return type(config).model_validate(data)

    def _codec_of_init_run(self, config: Any, run: Path) -> Any:
        """A model started from another run (``model.init_from``) must see the latents that run
        learnt: its data-fitted codec is reused (the plan has refused a different codec or video
        parameterisation: :func:`wamkit.core.plan.init_run_problems`)."""
        lc = config.model.latent_codec
        theirs = ck.read_run_config(run).model.latent_codec
        if not isinstance(lc, FittedCodecConfig) or lc.weights is not None or theirs.weights is None:
            return config
        self._say(f"latent codec {lc.type!r}: the weights of {run} (model.init_from)")
        data = config.model_dump(mode="json")
        data["model"]["latent_codec"]["weights"] = theirs.weights
        return type(config).model_validate(data)

    def _wrap(self) -> torch.nn.Module | None:
        """DDP, or FSDP (``fully_shard``) with one shard unit per transformer block — both
        halves of a block enter through its ``__call__``, where FSDP gathers it — plus the
        root. Returns the module to call (DDP), or None when the model is sharded in place."""
        dev = self.device if self.device.type == "cuda" else None
        if not self.fsdp:
            # an expert whose output no target reads gets no gradient there (video-pretrain: no action
            # loss; the no-future control: no video loss, the backbone's last block and head unused)
            unused = not {"action", "video"} <= self.model.experts_read()
            return torch.nn.parallel.DistributedDataParallel(self.model, device_ids=[dev] if dev else None,
                                                             find_unused_parameters=unused)
        from torch.distributed.device_mesh import init_device_mesh
        from torch.distributed.fsdp import fully_shard

        mesh = init_device_mesh(self.device.type, (self.world,))
        for m in compiled.regions(self.model):  # the transformer blocks
            fully_shard(m, mesh=mesh)
        fully_shard(self.model, mesh=mesh)
        return None

    def _full_states(self) -> tuple[dict[str, torch.Tensor], dict]:
        """Model weights and optimizer state (by parameter name), gathered whole."""
        if not self.fsdp:
            return self.model.state_dict(), ck.optimizer_state_by_name(self.opt.state_dict(), self.names)
        from torch.distributed.checkpoint.state_dict import (
            StateDictOptions,
            get_model_state_dict,
            get_optimizer_state_dict,
        )

        opts = StateDictOptions(full_state_dict=True, cpu_offload=True)
        return get_model_state_dict(self.model, options=opts), get_optimizer_state_dict(self.model, self.opt, options=opts)

    def _load_optimizer(self, by_name: dict) -> None:
        if not self.fsdp:
            self.opt.load_state_dict(ck.optimizer_state_by_id(by_name, self.names))
            return
        from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict

        set_optimizer_state_dict(self.model, self.opt, by_name, options=StateDictOptions(full_state_dict=True))

    def _sinks(self) -> list:
        """Optional scalar sinks: TensorBoard and W&B (offline unless WANDB_MODE says otherwise)."""
        t, sinks = self.cfg.train, []
        if t.tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise TrainingError("train.tensorboard needs the tensorboard package (pip install tensorboard)") from None
            writer = SummaryWriter(str(self.run / "tensorboard"))
            sinks.append(lambda row: [writer.add_scalar(k, v, row["step"]) for k, v in row.items() if k != "step"])
        if t.wandb:
            try:
                import wandb
            except ImportError:
                raise TrainingError("train.wandb needs the wandb package (pip install wandb)") from None
            wb = wandb.init(project="wamkit", name=self.run.name, dir=str(self.run),
                            mode=os.environ.get("WANDB_MODE", "offline"), config=self.cfg.model_dump(mode="json"))
            sinks.append(lambda row: wb.log(row, step=row["step"]))
        return sinks

    def _say(self, msg: str) -> None:
        if self.main:
            self.log(msg)

    # ------------------------------------------------------------------ one step
    def _micro(self, raw: dict, micro: int) -> tuple[torch.Tensor, dict]:
        t = self.cfg.train
        n, gb = len(raw["prompt"]), t.batch_size * self.world
        batch = self.encoder(raw, self.sources, augment=augment_streams(t.seed, micro, gb, self.rank, n))
        noise = sample_noise(t.seed, micro, gb, self.rank, n)
        with _autocast(t, self.device):  # forward() is losses(); DDP syncs gradients through it
            return (self.ddp or self.model)(batch, noise)

    def _mean(self, values: dict[str, float]) -> dict[str, float]:
        """Average scalars over ranks (what one process with the global batch would log)."""
        if self.world == 1:
            return values
        keys = sorted(values)
        buf = torch.tensor([values[k] for k in keys], dtype=torch.float64)
        dist.all_reduce(buf)
        return {k: float(v) / self.world for k, v in zip(keys, buf)}

    def train(self, stop_after: int | None = None) -> dict[str, float]:
        """Train to ``train.steps`` (or stop, with a checkpoint, after ``stop_after``)."""
        t = self.cfg.train
        end = min(t.steps, stop_after) if stop_after else t.steps
        accum = t.grad_accum
        total_micro = t.steps * accum
        it = bar = None
        try:
            if self.main:  # a run that reads every window fills its caches first (the other ranks wait)
                self.encoder.fill_caches(self.dataset, self.sources, self._say,
                                         reads=(t.steps - self.step) * accum * t.batch_size * self.world)
            if self.world > 1:
                dist.barrier()
            loader = make_loader(self.dataset, t, self.step * accum, total_micro, self.rank, self.world, self.workers)
            metrics_path = self.run / "metrics.jsonl"
            it = start_loader(loader, self.workers)
            if self.main:
                from tqdm import tqdm

                bar = tqdm(total=t.steps, initial=self.step, desc="train", unit="step", dynamic_ncols=True,
                           file=sys.stderr, mininterval=1.0)
            self.model.train()
            with StopSignals(self._say) as stop:
                last = self._loop(it, end, bar, metrics_path, stop)
        except BaseException:
            self._forget_failed_start()
            raise
        finally:
            del it  # shuts the loader's workers down now
            if bar is not None:
                bar.close()
            self.close()
        return last

    def close(self) -> None:
        """Release the run folder (train() does when it returns or fails)."""
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __del__(self) -> None:
        if "_lock" in vars(self):  # __init__ got as far as the lock
            self.close()

    def _any_rank(self, flag: bool) -> bool:
        """``flag`` of any rank (every rank gets the same answer, so all take the same branch)."""
        if self.world > 1:
            t = torch.tensor([int(flag)], device=self.device if dist.get_backend() == "nccl" else "cpu")
            dist.all_reduce(t, op=dist.ReduceOp.MAX)
            flag = bool(t.item())
        return flag

    def _loop(self, it, end: int, bar, metrics_path: Path, stop: StopSignals) -> dict[str, float]:
        t = self.cfg.train
        accum = t.grad_accum
        window_t0, window_steps, last = time.perf_counter(), 0, {}
        while self.step < end:
            self.opt.zero_grad(set_to_none=True)
            terms: dict[str, float] = {}
            loss_sum = 0.0
            for a in range(accum):
                micro = self.step * accum + a
                try:
                    raw = next(it)
                except RuntimeError:
                    if stop.signum is None:
                        raise
                    # the stop signal reached the loader's workers too (a SIGTERM to the whole
                    # group): drop this partial step, keep the last completed one
                    self.opt.zero_grad(set_to_none=True)
                    self._stop_now(stop)
                    return last
                total, outs = self._micro(raw, micro)
                if not torch.isfinite(total):
                    bad = [n for n, o in outs.items() if not torch.isfinite(o.loss)]
                    raise TrainingError(f"non-finite loss at step {self.step + 1} (target(s): {', '.join(bad) or 'total'});"
                                        f" last good checkpoint: {self.last_ckpt or 'none'}")
                (total / accum).backward()
                loss_sum += float(total.detach()) / accum
                for n, o in outs.items():
                    terms[f"loss/{n}"] = terms.get(f"loss/{n}", 0.0) + float(o.loss.detach()) / accum
                    for k, v in (o.metrics or {}).items():  # a target's own metrics: "<target>/<name>"
                        terms[f"{n}/{k}"] = terms.get(f"{n}/{k}", 0.0) + float(v) / accum
            norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), t.grad_clip)
            grad_norm = float(norm.full_tensor() if hasattr(norm, "full_tensor") else norm)
            self.opt.step()
            lr = self.sched.get_last_lr()[0]
            self.sched.step()
            self.step += 1
            window_steps += 1
            avg = self._mean({"loss": loss_sum, **terms})
            loss_sum, terms = avg.pop("loss"), avg
            row = {"step": self.step, "loss": loss_sum, **terms, "lr": lr, "grad_norm": grad_norm,
                   "threads": torch.get_num_threads(), "loader_workers": self.workers}
            if self.governor is not None and self.governor.step() is not None:
                self._say(f"threads: {self.governor.threads} from step {self.step + 1} (adaptive, train.threads: 0)")
            last = row
            if self.main:
                with open(metrics_path, "a") as f:
                    f.write(json.dumps(row) + "\n")
                for sink in self.sinks:
                    sink(row)
                bar.update(1)
                bar.set_postfix(loss=f"{loss_sum:.4f}", **self.encoder.cache_progress(len(self.dataset)))
                if self.step % t.log_every == 0 or self.step == t.steps:
                    dt = time.perf_counter() - window_t0
                    sps = window_steps / dt
                    line = (f"step {self.step}/{t.steps} | loss {loss_sum:.4f} | "
                            + " | ".join(f"{k} {v:.4f}" for k, v in terms.items())
                            + f" | lr {lr:.2e} | {sps:.2f} steps/s | "
                            f"{sps * t.batch_size * accum * self.world:.1f} samples/s")
                    bar.write(line, file=sys.stderr)
                    window_t0, window_steps = time.perf_counter(), 0
            if self.step % t.save_every == 0 or self.step == end:
                self.save()
            pause_point(self.step, stop, self.rank)  # a test's stop signal lands here (unset: nothing)
            if self._any_rank(stop.signum is not None):  # every rank stops after the same step
                self._stop_now(stop)
                break
        return last

    def _stop_now(self, stop: StopSignals) -> None:
        """Checkpoint the last completed step (unless it is saved) and record why training stopped."""
        if self.last_step_saved != self.step:
            self.save()
        self.stopped_by = stop.name or "a stop signal on another rank"

    def save(self) -> None:
        self.last_step_saved = self.step
        # never a normal checkpoint of broken weights; each rank checks what it holds (a shard
        # under FSDP) and all ranks agree before the collective below
        bad = [n for n, p in self.model.named_parameters()
               if not torch.isfinite(p.to_local() if hasattr(p, "to_local") else p).all()]
        if self._any_rank(bool(bad)):
            raise TrainingError(f"non-finite weights after step {self.step} ({', '.join(bad[:4]) or 'on another rank'}"
                                f"{', ...' if len(bad) > 4 else ''}); not saved; last good checkpoint: "
                                f"{self.last_ckpt or 'none'}")
        model_state, optim_state = self._full_states()  # collective under FSDP: every rank calls it
        if self.main:
            try:
                self.last_ckpt = ck.save_checkpoint(self.run, self.step, model_state, optim_state, self.sched,
                                                    {"world": self.world, "parallel": self.cfg.train.parallel},
                                                    self.normalizer.to_json(), keep=self.cfg.train.keep_checkpoints,
                                                    config_text=self.config_text)
            except OSError as exc:
                raise TrainingError(f"checkpoint of step {self.step} could not be written in {self.run / 'checkpoints'} "
                                    f"({exc.strerror or exc}{': ' + str(exc.filename) if exc.filename else ''}); "
                                    f"last good checkpoint: {self.last_ckpt or 'none'}") from exc
        if self.world > 1:
            dist.barrier()
