"""One thread policy for every wamkit process: the trainer, its loader workers, the teachers it
runs and the evaluation workers size their threads from the cores this process may actually
use, and OpenMP threads do not spin for long while they wait.

Why (``benchmarks/contention.py``, 2-core machine, CPU default): a training step with torch's
default 2 OpenMP threads took 0.66 s alone and **20.6 s** beside one other 2-thread torch job —
each parallel region waits at a barrier for a thread the kernel has descheduled, and the waiting
threads spin (libgomp's default spin count), taking the core the late thread needs. Bounding the
spin (``GOMP_SPINCOUNT``) costs a few per cent alone and removes the collapse.

* cores: the CPUs in this process's affinity mask, capped by a cgroup CPU quota
  (``cpu.max``, v2; ``cpu.cfs_quota_us``, v1) — what a container or ``taskset`` grants, not
  what the machine has;
* torch intra-op threads = those cores (``train.threads`` / ``eval --threads`` override),
  inter-op threads 1, OpenCV threads the same number, loader workers 1 thread each;
* ``GOMP_SPINCOUNT`` (unless set): read once, when libgomp loads, so :func:`bound_spinning`
  runs before anything imports torch (the ``wamkit`` command does it first); the value in
  effect is recorded with the run.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

SPINCOUNT = "100000"  # libgomp's default is 300000 (×1000 when OMP_WAIT_POLICY=active)
_spin_source = "not bounded (torch's defaults)"


def bound_spinning() -> None:
    """Bound how long idle OpenMP threads spin, unless the user chose (``GOMP_SPINCOUNT`` or
    ``OMP_WAIT_POLICY`` set); has an effect only before torch is imported. The ``wamkit`` command
    (:func:`wamkit.cli.entry`), ``python -m wamkit`` and wamkit's child processes call it first."""
    global _spin_source
    if "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        _spin_source = "the environment's"
    elif "torch" in sys.modules:
        _spin_source = "not bounded (torch was imported first)"
    else:
        os.environ["GOMP_SPINCOUNT"] = SPINCOUNT
        _spin_source = "set by wamkit before torch loaded"


def spin_setting() -> str:
    """The OpenMP wait settings in effect and where they came from (for ``wamkit info`` and runs)."""
    said = ", ".join(f"{k}={os.environ[k]}" for k in ("GOMP_SPINCOUNT", "OMP_WAIT_POLICY") if k in os.environ)
    return f"{said or 'GOMP_SPINCOUNT unset'} ({_spin_source})"


def _quota(root: Path = Path("/sys/fs/cgroup")) -> float | None:
    """CPUs granted by the cgroup CPU quota, or None when there is no quota."""
    try:
        quota, period = (root / "cpu.max").read_text().split()[:2]  # v2: "max 100000" or "200000 100000"
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        quota = int((root / "cpu" / "cpu.cfs_quota_us").read_text())
        period = int((root / "cpu" / "cpu.cfs_period_us").read_text())
        return None if quota <= 0 else quota / period
    except (OSError, ValueError):
        return None


def available_cores() -> int:
    """CPUs this process may run on: its affinity mask, capped by the cgroup quota."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    quota = _quota()
    if quota is not None:
        cores = min(cores, max(1, math.ceil(quota)))
    return max(1, cores)


def configure(threads: int | None = None) -> dict[str, Any]:
    """Apply the policy to this process (``threads``: intra-op threads, default the available
    cores) and return what is in effect, to record with the run."""
    import torch

    n = threads or available_cores()
    torch.set_num_threads(n)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:  # only settable before the first inter-op work; keep what is there
        pass
    if "cv2" in sys.modules:
        sys.modules["cv2"].setNumThreads(n)
    return {"threads": n, "cores": available_cores(), "interop_threads": torch.get_num_interop_threads(),
            "gomp_spincount": os.environ.get("GOMP_SPINCOUNT"), "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
            "spin": _spin_source}


def _runqueue_wait_ns() -> int | None:
    """Nanoseconds this process's threads have spent runnable but waiting for a CPU
    (``/proc/self/task/*/schedstat``), or None where the kernel does not report it."""
    total, seen = 0, False
    for stat in Path("/proc/self/task").glob("*/schedstat"):
        try:
            total += int(stat.read_text().split()[1])
            seen = True
        except (OSError, IndexError, ValueError):  # a thread that just ended
            continue
    return total if seen else None


def _idle_cpu_s(path: Path = Path("/proc/stat")) -> float | None:
    """CPU-seconds the whole machine has spent idle (idle + iowait, ``/proc/stat``), or None."""
    try:
        fields = path.read_text().split("\n", 1)[0].split()
        return (int(fields[4]) + int(fields[5])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class ThreadGovernor:
    """Adaptive intra-op threads (``train.threads: 0``): every ``every_s`` seconds, at a step
    boundary (:meth:`step`, from the thread that runs the model), compare how long this
    process's threads waited for a CPU with the time they could have run. Above ``high`` (other
    processes hold the cores: each parallel region would wait for a descheduled thread) the
    threads are halved. They are doubled again, up to ``most``, only when the waits are below
    ``low`` **and** the machine had a free core for each added thread at least half the window
    (``/proc/stat``'s idle time: at one thread beside another job this process waits little, yet a
    second thread would find no core) **and** a back-off has passed: after each halving the next
    try waits twice as long as the last one did (``every_s`` doubling up to ``max_backoff_s``;
    back to ``every_s`` once a doubled count holds a whole window). Without the last two, two
    governed processes on two cores doubled together every few seconds into the collapse the
    halving avoids (0.2 instead of ~1 step/s, 2026-12-25).

    ``sample``: ``() -> (seconds, runqueue wait ns[, machine idle CPU-seconds])``; the clock and
    ``/proc`` by default (without the third value the idle test is skipped)."""

    def __init__(self, most: int, every_s: float = 2.0, high: float = 0.2, low: float = 0.05,
                 sample=None, apply=None, max_backoff_s: float = 120.0) -> None:
        import time

        self.most, self.threads, self.every_s, self.high, self.low = most, most, every_s, high, low
        self._sample = sample or (lambda: (time.monotonic(), _runqueue_wait_ns(), _idle_cpu_s()))
        self._clock = (lambda: self._sample()[0]) if sample is not None else time.monotonic
        self._apply = apply or self._set
        self.last = self._sample()
        self.enabled = self.last[1] is not None and most > 1
        self.changes = 0
        self.max_backoff_s, self.backoff_s, self.retry_at = max_backoff_s, every_s, self.last[0]

    @staticmethod
    def _set(n: int) -> None:
        import torch

        torch.set_num_threads(n)

    def step(self) -> int | None:
        """The new thread count when it changed, else None."""
        if not self.enabled or self._clock() - self.last[0] < self.every_s:  # /proc is read only when due
            return None
        now = self._sample()
        elapsed = now[0] - self.last[0]
        waited = (now[1] - self.last[1]) / 1e9 / (elapsed * self.threads)  # share of each thread's time
        idle = (now[2] - self.last[2]) / elapsed if len(now) > 2 and now[2] is not None and self.last[2] is not None \
            else None  # idle cores, on average over the window
        self.last = now
        want = self.threads
        if waited > self.high and self.threads > 1:
            want = max(1, self.threads // 2)
            self.retry_at = now[0] + self.backoff_s
            self.backoff_s = min(self.max_backoff_s, 2 * self.backoff_s)
        elif waited < self.low and self.threads < self.most:
            grown = min(self.most, self.threads * 2)
            if now[0] >= self.retry_at and (idle is None or idle >= 0.5 * (grown - self.threads)):
                want = grown
        elif waited <= self.high and self.threads == self.most:  # the full count held a window
            self.backoff_s = self.every_s
        if want == self.threads:
            return None
        self.threads = want
        self._apply(want)
        self.changes += 1
        return want


_governor: ThreadGovernor | None = None


def governor() -> ThreadGovernor | None:
    """This process's thread governor (set by :func:`apply_policy` with adaptive threads), stepped
    by every phase's loop: training, the codec fit, the teachers, evaluation
    (:class:`wamkit.runtime.progress.PhaseProgress`); None when the threads are fixed."""
    return _governor


def apply_policy(threads: int = 0, setting: str = "train.threads", most: int | None = None
                 ) -> tuple[dict[str, Any], ThreadGovernor | None, str]:
    """The policy for a process's main work: ``threads`` intra-op threads, or 0 for adaptive
    (start at ``most``, default the available cores; the governor halves and restores them).
    Returns what is in effect, the governor (None when fixed, also installed as :func:`governor`)
    and the line that says so (``setting`` names the knob)."""
    global _governor
    info = configure(threads or most or None)
    gov = ThreadGovernor(info["threads"]) if not threads else None
    _governor = gov if gov is not None and gov.enabled else None
    mode = "adaptive" if _governor is not None else "fixed"
    return info, gov, f"threads: {info['threads']} of {info['cores']} available cores ({mode}; {setting})"


def trainer_threads(threads: int) -> tuple[dict[str, Any], ThreadGovernor | None, str]:
    """The trainer's policy for ``train.threads`` (0: adaptive): :func:`apply_policy`."""
    return apply_policy(threads, "train.threads")


def single_threaded() -> None:
    """A helper process's policy (loader workers, teachers' workers): one thread everywhere."""
    configure(1)
