"""The closed-loop evaluation harness: episodes, workers, results on disk, resume, summary.

::

    <out>/
      eval.json                      what was evaluated: policy identity (checkpoint hash), spec
      episodes/<cell>/<task>/<k>.json one per finished episode (seed, success, steps, latency)
      videos/<cell>__<task>__<k>.mp4 selected rollouts, cameras side by side
      summary.json, summary.md       success per cell and task, per axis, throughput
      robustness.png                 (suites with perturbations) success per axis and level

A *cell* is a :class:`~wamkit.runtime.eval.perturb.Perturbation` label (``clean``, ``camera-2``, ...).
Episode ``k`` of a task has the same seed in every cell, so cells are paired comparisons.
Resuming: episodes whose JSON exists are never rerun; an existing ``eval.json`` that names
another checkpoint or spec is refused (:class:`EvalError`) before anything runs.

Workers (``workers`` > 0) are long-lived processes started from a forkserver; each loads the
policy once and keeps its environments per task for reuse, and the parent writes every result
atomically as it arrives. With ``batch`` > 1 a worker runs that many episodes of a wamkit
policy in lockstep, re-planning them in one batched call (:mod:`wamkit.runtime.eval.episode`).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import queue as queue_mod
import sys
import time
import traceback
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np

from wamkit.core.io import write_text_atomic
from wamkit.core.registry import simulator
from wamkit.runtime.eval.episode import run_episode, run_lockstep  # noqa: F401 (run_episode: API)
from wamkit.runtime.eval.perturb import Perturbation
from wamkit.runtime.eval.protocol import PolicyError
from wamkit.runtime.eval.spec import DEFAULT_TASKS, EvalError, EvalSpec, PolicySpec, episode_seed, suite_cells  # noqa: F401
from wamkit.runtime.eval.summary import plot_robustness, summarize, summary_markdown  # noqa: F401
from wamkit.runtime.locks import FolderInUse, FolderLock
from wamkit.runtime.procs import alive
from wamkit.runtime.video import write_mp4

# --------------------------------------------------------------------------- policies


def detect_kind(path: str) -> str:
    if path == "expert":
        return "expert"
    p = Path(path).expanduser()
    if (p / "config.yaml").is_file() or ((p / "model.safetensors").is_file() and (p / "trainer.json").is_file()):
        return "wamkit"
    from wamkit.runtime.eval.peers import resolve_pretrained_path

    try:
        resolve_pretrained_path(p)
    except PolicyError as exc:
        raise EvalError(f"{path}: neither a wamkit run/checkpoint (config.yaml, model.safetensors) nor a lerobot "
                        f"policy ({exc})") from None
    return "lerobot"


def build_policy(spec: PolicySpec, task: str | None = None, env: str = "metaworld"):
    if spec.kind == "wamkit":
        from wamkit.runtime.eval.policy import WamPolicy

        policy = WamPolicy(spec.path, verify=False, **spec.options)  # policy_identity verified it, once
        # the simulators render every camera at one size (policy.image_size, the first camera's): the
        # policy is told to expect it, as an export declares its sizes (a camera trained at another
        # size is fitted as always, without a warning the user cannot act on)
        policy.image_sizes = {c: tuple(policy.image_size) for c in policy.cameras}
        return policy
    if spec.kind == "lerobot":
        from wamkit.runtime.eval.peers import load_peer

        return load_peer(spec.path, **spec.options)
    if spec.kind == "expert":
        return simulator(env).expert(task)
    raise EvalError(f"unknown policy kind {spec.kind!r} (allowed: wamkit, lerobot, expert)")


def policy_identity(spec: PolicySpec) -> dict[str, Any]:
    """What the results were produced by: kind, resolved weights file and its SHA-256."""
    if spec.kind == "expert":
        return {"kind": "expert"}
    from wamkit.core.errors import CheckpointError
    from wamkit.core.runs import checksums, file_digest
    from wamkit.runtime.eval.peers import resolve_pretrained_path
    from wamkit.runtime.eval.policy import resolve_checkpoint

    try:
        weights = (resolve_checkpoint(spec.path)[1] if spec.kind == "wamkit"
                   else resolve_pretrained_path(spec.path)) / "model.safetensors"
    except PolicyError as exc:
        raise EvalError(str(exc)) from None
    # a wamkit checkpoint was verified just now by resolve_checkpoint: its recorded digest, no second read
    recorded = checksums(weights.parent).get(weights.name) if spec.kind == "wamkit" else None
    if recorded is None:
        try:
            recorded = file_digest(weights)
        except CheckpointError as exc:
            raise EvalError(str(exc)) from None
    return {"kind": spec.kind, "weights": str(weights.resolve()), "sha256": recorded,
            "options": dict(sorted(spec.options.items()))}


# --------------------------------------------------------------------------- workers

RENDER_MODES = ("lazy", "every-step")


def effective_batch(spec: PolicySpec, eval_spec: EvalSpec, batch: int) -> int:
    """Episodes run in lockstep: ``batch`` for a wamkit policy in a ``lockstep`` simulator, else 1."""
    return max(1, batch) if spec.kind == "wamkit" and simulator(eval_spec.env).lockstep else 1


class _Runner:
    """A policy plus a pool of envs per task (reused across cells and episodes); runs jobs one
    at a time, or in lockstep with calls of ``batch`` (> 1 only where :func:`effective_batch` allows)."""

    def __init__(self, spec: PolicySpec, eval_spec: EvalSpec, batch: int = 1, slots: int | None = None,
                 render: str = "lazy") -> None:
        self.spec, self.eval_spec, self.batch = spec, eval_spec, max(1, batch)
        self.lazy = render == "lazy"
        self.slots = max(1, min(slots or self.batch, self.batch))  # episodes at once; calls padded to batch
        self.policies: dict[str | None, Any] = {}
        self.idle: dict[str, list[Any]] = {}  # task -> envs not in use
        self.current: list[dict[str, Any]] = []  # the jobs running (named when one fails)

    def policy(self, task: str):
        key = task if self.spec.kind == "expert" else None
        if key not in self.policies:
            self.policies[key] = build_policy(self.spec, task, self.eval_spec.env)
        return self.policies[key]

    def env(self, task: str, cell: str, image_size, camera_keys):
        """An env of ``task`` (built when none is idle), set to ``cell``; :func:`evaluate` has
        checked that the simulator runs here and that only a ``perturbable`` one gets perturbation cells."""
        sim = simulator(self.eval_spec.env)
        if self.idle.get(task):
            env = self.idle[task].pop()
        else:
            if not sim.lockstep:  # other tasks' idle envs go first: a LIBERO scene's renderer torn down
                self._close_idle()  # after another scene was built corrupts that scene's frames
            renders = sim.render_identity() or None
            if renders != self.eval_spec.frames:  # e.g. a worker started with other settings
                raise EvalError(f"--env {self.eval_spec.env}: this process renders {renders or 'the defaults'}, "
                                f"the evaluation records {self.eval_spec.frames or 'the defaults'}")
            env = sim.make(task, image_size=image_size, cameras=tuple(camera_keys),
                           max_steps=budget(self.eval_spec, task), lazy=self.lazy)
        if sim.perturbable:
            env.perturbation = Perturbation.parse(cell)
        return env

    def release(self, task: str, env) -> None:
        """Take ``env`` back for the next episode of ``task``. For a lockstep simulator jobs come task
        after task within an episode index, so a worker needs about one env per task plus its lockstep
        slots: beyond ``batch`` + tasks idle envs, those of other tasks are closed (oldest first). Other
        simulators' jobs come task by task (:func:`job_order`) and their envs can be large (a LIBERO
        scene holds ~1 GB): one idle env is kept."""
        self.idle.setdefault(task, []).append(env)
        others = [(t, e) for t, envs in self.idle.items() if t != task for e in envs]
        keep = self.batch + len(self.eval_spec.tasks) if simulator(self.eval_spec.env).lockstep else 1
        extra = sum(map(len, self.idle.values())) - keep
        for t, e in others[:max(0, extra)]:
            self.idle[t].remove(e)
            e.close()

    def _close_idle(self) -> None:
        for envs in self.idle.values():
            while envs:
                envs.pop().close()

    def _env_for(self, job: dict[str, Any]):
        policy = self.policy(job["task"])
        return self.env(job["task"], job["cell"], tuple(policy.image_size), list(policy.cameras))

    def run(self, next_job: Callable[[], dict[str, Any] | None], done, check: Callable[[], None] | None = None
            ) -> None:
        """Every job ``next_job()`` gives (None: no more); ``done(job, record, frames)`` per
        episode; ``check()`` between episodes and, in lockstep, every step (it may raise to stop)."""
        if self.batch > 1:
            return run_lockstep(self.policy(""), next_job, self._env_for, lambda j, e: self.release(j["task"], e),
                                self.slots, budget(self.eval_spec, None), done, self.current, check, pad_to=self.batch)
        while (job := next_job()) is not None:
            if check is not None:
                check()
            self.current[:] = [job]
            env = self._env_for(job)
            try:
                rec, frames = run_episode(self.policy(job["task"]), env, job["task"], job["cell"], job["episode"],
                                          job["seed"], budget(self.eval_spec, job["task"]), job["record"],
                                          job.get("action_dim"))
            finally:
                self.release(job["task"], env)
            done(job, rec, frames)

    def close(self) -> None:
        for envs in self.idle.values():
            for env in envs:
                env.close()


def _worker(spec: PolicySpec, eval_spec: EvalSpec, jobs, results, threads: int, parent: int,
            batch: int = 1, slots: int | None = None, render: str = "lazy") -> None:
    warnings.filterwarnings("ignore")
    from wamkit.runtime.procs import watch_owner
    from wamkit.runtime.threads import apply_policy

    watch_owner(parent)  # gone with the evaluation, even when blocked on a job queue its death left half-written
    # torch, inter-op and OpenCV threads of this worker: its share of the cores, fixed (a changing count would
    # change float summation and so the episodes; bit-identical in any worker is a tested promise)
    apply_policy(threads, "eval --threads")
    runner = None
    stop = False

    def check():
        if not alive(parent):  # the evaluation was killed: do not linger, and do not
            results.cancel_join_thread()  # wait at exit to flush results nobody will read
            raise SystemExit(0)


    def next_job():
        nonlocal stop
        while not stop:
            try:
                job = jobs.get(timeout=2)
            except queue_mod.Empty:
                job = ...
            check()
            if job is None:
                stop = True
            elif job is not ...:
                return job
        return None

    def done(job, rec, frames):
        check()
        results.put(("ok", job, rec, frames))

    try:
        runner = _Runner(spec, eval_spec, batch, slots, render)
        runner.run(next_job, done, check)
    except (PolicyError, EvalError) as exc:  # a known fault: its message says what and where
        results.put(("fault", list(runner.current) if runner else [], str(exc), None))
    except Exception:
        results.put(("error", list(runner.current) if runner else [], traceback.format_exc(), None))
    finally:
        if runner is not None:
            runner.close()


# --------------------------------------------------------------------------- the whole evaluation


def episode_path(out: Path, cell: str, task: str, episode: int) -> Path:
    return out / "episodes" / cell / task / f"{episode:03d}.json"


def _episode_done(path: Path, log: Callable[[str], None]) -> bool:
    """Whether ``path`` holds a complete episode result; a damaged one (a torn write from before
    results were atomic, a truncated copy) is named, removed and run again."""
    if not path.is_file():
        return False
    try:
        rec = json.loads(path.read_text())
        if isinstance(rec, dict) and isinstance(rec.get("success"), bool) and "steps" in rec:
            return True
        why = "not an episode record"
    except (OSError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}"
    log(f"eval: {path} is damaged ({why}); running that episode again")
    path.unlink()
    return False


def _shown(field: str, value: Any) -> str:
    """A manifest value in a refusal; ``render`` in words (absent: the simulator's own assets)."""
    if field != "render":
        return repr(value)
    if not value:
        return "the simulator's own assets (no render settings)"
    return f"{value.get('meshes', '?')} meshes {value!r}" if isinstance(value, dict) else repr(value)


def check_results_dir(out: Path, manifest: dict[str, Any]) -> None:
    """Refuse a results dir made by another policy or spec; write the manifest otherwise."""
    path = out / "eval.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise EvalError(f"{path}: unreadable ({exc}); remove it or choose another --out") from None
        if not isinstance(old, dict):
            raise EvalError(f"{path}: not an evaluation manifest; remove it or choose another --out")
        old["policy"] = {"batch": 1, **(old.get("policy") or {})}  # folders from before lockstep ran one at a time
        diffs = [k for k in ("policy", "spec") if old.get(k) != manifest[k]]
        if diffs and not any((out / "episodes").rglob("*.json")):  # LIBERO's task names nest a folder
            diffs = []  # no episode was written under the old manifest (its run failed first): it is replaced
            write_text_atomic(path, json.dumps(manifest, indent=1) + "\n")
        if diffs:
            detail = []
            for k in diffs:
                a, b = old.get(k) or {}, manifest[k]
                keys = sorted({*a, *b})
                detail += [f"{k}.{x}: {_shown(x, a.get(x))} -> {_shown(x, b.get(x))}" for x in keys if a.get(x) != b.get(x)]
            hint = " (resume with the same --batch)" if old["policy"]["batch"] != manifest["policy"]["batch"] else ""
            if (old.get("spec") or {}).get("render") != manifest["spec"].get("render"):
                hint += " (its frames came from other render settings, e.g. WAMKIT_LIBERO_MESHES)"
            raise EvalError(f"{out} holds results of another evaluation ({'; '.join(detail)}){hint}; "
                            "use another --out, or delete the folder to start over")
        return
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(manifest, indent=1) + "\n")


def write_video(path: Path, frames: list[np.ndarray], fps: int = 20, scale: int = 3) -> None:
    """H.264 MP4 of RGB frames ``[H, W, 3]``, upscaled ``scale``× (nearest), written atomically."""
    try:
        write_mp4(path, frames, fps, scale)
    except Exception as exc:
        raise EvalError(f"{path}: cannot write the episode's video ({exc!r})") from None


def budget(spec: EvalSpec, task: str | None) -> int:
    """Step limit of ``task``'s episodes: ``spec.max_steps``, or when unset the simulator's for the task
    (LIBERO: the suite's; a lockstep run, ``task`` None, takes the simulator's default)."""
    if spec.max_steps is not None:
        return int(spec.max_steps)
    sim = simulator(spec.env)
    return sim.task_max_steps(task) if task is not None else sim.max_steps


def job_order(spec: EvalSpec, lockstep: bool) -> list[tuple[str, int, str]]:
    """``(cell, episode, task)`` in the order jobs are queued. Lockstep simulators: task after task
    within an episode index, so a worker's lockstep slots span the tasks and reuse one env each
    (instead of building ``batch`` envs of one task). Others: episode after episode within a task,
    so a worker reuses one env (a result does not depend on the order: each episode has its seed)."""
    if lockstep:
        return [(c, k, t) for c in spec.cells for k in spec.indices for t in spec.tasks]
    return [(c, k, t) for c in spec.cells for t in spec.tasks for k in spec.indices]


def evaluate(policy: PolicySpec, spec: EvalSpec, out: Path, workers: int = 0, threads: int | None = None,
             log: Callable[[str], None] | None = None, batch: int = 1, render: str = "lazy") -> dict[str, Any]:
    """Run every missing episode of ``spec`` for ``policy`` into ``out``; returns the summary.

    ``batch`` > 1: each worker (or this process) runs that many episodes of a wamkit policy in
    lockstep with batched re-plans (:func:`~wamkit.runtime.eval.episode.run_lockstep`); other
    policies run one episode at a time. ``render``: ``lazy`` (a camera renders when the policy, a
    video or a perturbation reads it) or ``every-step`` (as before lazy observations; the same
    episodes bit for bit, slower)."""
    if render not in RENDER_MODES:
        raise EvalError(f"render={render!r} (allowed: {', '.join(RENDER_MODES)})")
    log = log or (lambda m: print(m, file=sys.stderr, flush=True))
    out = Path(out)
    for c in spec.cells:
        Perturbation.parse(c)
    from wamkit.core.errors import UnknownComponent

    try:
        sim = simulator(spec.env)
        sim.check()
    except (UnknownComponent, ValueError) as exc:
        raise EvalError(f"--env {spec.env}: {exc}") from None
    try:
        sim.check_tasks(spec.tasks)
        if policy.kind == "expert":  # the scripted expert covers every task, or nothing is written
            for task in spec.tasks:
                sim.expert(task)
    except ValueError as exc:
        raise EvalError(f"--tasks: {exc}") from None
    if not sim.perturbable and spec.cells != ("clean",):
        raise EvalError(f"the robustness suite perturbs scenes; simulator {spec.env!r} is not perturbable, "
                        f"it runs the clean suite only")
    identity = policy_identity(policy)  # reads the checkpoint: its errors come first
    try:
        spec = dataclasses.replace(spec, frames=sim.render_identity() or None)
    except ValueError as exc:
        raise EvalError(f"--env {spec.env}: {exc}") from None
    manifest = {"policy": identity, "spec": spec.key()}
    batch = effective_batch(policy, spec, batch)
    manifest["policy"]["batch"] = batch  # it enters the arithmetic
    root = out.resolve()
    for task in spec.tasks:  # task names become folder and file names under --out
        if not episode_path(out, spec.cells[0], task, 0).resolve().is_relative_to(root) or "__" in task:
            raise EvalError(f"--tasks: {task!r} would name files outside {out} (or clash with the video names)")
    lock = FolderLock(out, "wamkit eval", log)
    try:
        lock.acquire()  # one writer per results folder, for its whole life
    except FolderInUse as exc:
        raise EvalError(str(exc)) from None
    try:
        return _evaluate(policy, spec, out, workers, threads, log, manifest, batch, render)
    finally:
        lock.release()


def _evaluate(policy: PolicySpec, spec: EvalSpec, out: Path, workers: int, threads: int | None,
              log: Callable[[str], None], manifest: dict[str, Any], batch: int, render: str) -> dict[str, Any]:
    check_results_dir(out, manifest)
    width = simulator(spec.env).action_dim
    jobs = []
    for cell, k, task in job_order(spec, simulator(spec.env).lockstep):
        if not _episode_done(episode_path(out, cell, task, k), log):
            jobs.append({"cell": cell, "task": task, "episode": k, "seed": episode_seed(spec.seed, task, k),
                         "record": k - spec.first_episode < spec.videos, "action_dim": width})
    total = len(spec.cells) * len(spec.tasks) * spec.episodes
    log(f"eval: {len(jobs)} of {total} episodes to run ({total - len(jobs)} done) -> {out}")
    t0 = time.perf_counter()
    done = 0

    def save(job, rec, frames):
        nonlocal done
        if frames:
            name = f"{job['cell']}__{job['task'].replace('/', '-')}__{job['episode']:03d}.mp4"  # libero_object/0
            write_video(out / "videos" / name, frames)
        write_text_atomic(episode_path(out, job["cell"], job["task"], job["episode"]), json.dumps(rec, indent=1))
        done += 1
        log(f"eval: [{done}/{len(jobs)}] {job['cell']} {job['task']} #{job['episode']}: "
            f"{'success' if rec['success'] else 'fail'} in {rec['steps']} steps")

    if jobs and workers <= 0:
        import torch

        before = torch.get_num_threads()
        if threads:
            torch.set_num_threads(threads)
        runner = _Runner(policy, spec, batch, render=render)
        todo = iter(jobs)
        try:
            runner.run(lambda: next(todo, None), save)
        finally:
            runner.close()
            torch.set_num_threads(before)
    elif jobs:
        _run_parallel(policy, spec, jobs, min(workers, len(jobs)), threads, save, batch, render)
    wall = time.perf_counter() - t0
    summary = summarize(out, spec)
    summary["throughput"] = {"episodes_run": len(jobs), "wall_s": round(wall, 2), "workers": workers,
                             "batch": batch,
                             "episodes_per_min": round(60 * len(jobs) / wall, 2) if jobs and wall > 0 else None}
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    write_text_atomic(out / "summary.md", summary_markdown(summary))
    if len(spec.cells) > 1:
        plot_robustness(summary, out / "robustness.png")
    return summary


def _run_parallel(policy, spec, jobs, n, threads, save, batch, render) -> None:
    ctx = mp.get_context("forkserver")
    jq, rq = ctx.Queue(), ctx.Queue()
    from wamkit.runtime.threads import available_cores

    threads = threads or max(1, available_cores() // n)
    slots = -(-len(jobs) // n)  # a small evaluation is shared out evenly, not taken `batch` at a time by one worker
    procs = [ctx.Process(target=_worker, args=(policy, spec, jq, rq, threads, os.getpid(), batch, slots, render),
                         daemon=True)
             for _ in range(n)]
    for p in procs:
        p.start()
    for job in jobs:
        jq.put(job)
    for _ in procs:
        jq.put(None)
    pending = len(jobs)
    try:
        while pending:
            try:
                status, job, rec, frames = rq.get(timeout=5)
            except queue_mod.Empty:
                if not any(p.is_alive() for p in procs):
                    raise EvalError(f"eval workers exited with {pending} episodes unfinished") from None
                continue
            if status in ("error", "fault"):
                where = (f"episode{'s' if len(job) > 1 else ''} "
                         + ", ".join(f"{j['cell']}/{j['task']}/{j['episode']}" for j in job)) if job else "worker start-up"
                raise EvalError(f"eval: {where} failed: {rec}" if status == "fault" else f"eval: {where} failed:\n{rec}")
            save(job, rec, frames)
            pending -= 1
    finally:
        for p in procs:
            if p.is_alive():
                p.terminate()
            p.join(timeout=10)
        for q in (jq, rq):
            q.close()
            q.join_thread()
