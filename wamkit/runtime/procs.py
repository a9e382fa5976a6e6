"""Process hygiene: helper processes that never outlive their owner, and stop signals that
let a run finish its step and save before it exits (a scheduler's preemption loses no work).

* :func:`alive` / :func:`watch_owner`: a worker polls its owner's pid and exits the moment the
  owner is gone, whatever killed it (``kill -9`` included). DataLoader workers are forked by a
  forkserver, so their parent is not the trainer; they watch the trainer's pid directly.
* :func:`loader_worker_init`: what every training DataLoader worker runs first: ignore SIGINT
  (Ctrl-C reaches the whole terminal group; the trainer decides when to stop and shuts its workers
  down) and watch the trainer. SIGTERM keeps its default action, so ``terminate()`` still stops a
  worker; a SIGTERM sent to the whole group ends the workers at once, and the trainer then saves
  the last completed step.
* :class:`StopSignals`: while active in the main thread, the first SIGTERM/SIGINT is recorded
  (``signum``) for the loop to act on; a second one restores the default action and re-raises it.
* :func:`pause_point`: where the tests send their stop signals (set by environment variables; a
  real run never pauses).
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from types import FrameType

import psutil


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (a killed child nobody reaped yet)."""
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False
    except psutil.AccessDenied:  # another user's process: it exists
        return True


def watch_owner(pid: int, interval: float = 0.5) -> threading.Thread:
    """A daemon thread that ends this process (``os._exit(0)``) once ``pid`` is gone."""

    def watch() -> None:
        while alive(pid):
            time.sleep(interval)
        os._exit(0)

    thread = threading.Thread(target=watch, name=f"watch-owner-{pid}", daemon=True)
    thread.start()
    return thread


def loader_worker_init(owner: int, worker_id: int) -> None:
    """``worker_init_fn`` of the training DataLoader (bind ``owner`` with functools.partial)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_owner(owner)
    from wamkit.runtime.threads import single_threaded

    single_threaded()  # torch, its inter-op pool and OpenCV: one thread per worker


class StopSignals:
    """Context manager: record the first SIGTERM/SIGINT instead of dying (see the module doc)."""

    SIGNALS = (signal.SIGTERM, signal.SIGINT)

    def __init__(self, say=None) -> None:
        self.signum: int | None = None
        self._old: dict[int, object] = {}
        self._say = say or (lambda msg: print(msg, file=sys.stderr, flush=True))

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum else ""

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:  # the second signal: stop now, the default way
            self.restore()
            signal.raise_signal(signum)
            return
        self.signum = signum
        self._say(f"{signal.Signals(signum).name}: finishing this step, then saving a checkpoint "
                  f"(send it again to stop at once)")

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}

    def __exit__(self, *exc) -> None:
        self.restore()


PAUSE_AFTER_STEP = "WAMKIT_PAUSE_AFTER_STEP"
PAUSE_FILE = "WAMKIT_PAUSE_FILE"
PAUSE_RANK = "WAMKIT_PAUSE_RANK"


def pause_point(step: int, stop: StopSignals, rank: int = 0, timeout: float = 600.0) -> None:
    """A deterministic place for a test to send its stop signal: with ``WAMKIT_PAUSE_AFTER_STEP=N``
    (and ``WAMKIT_PAUSE_RANK=R``, else every rank) the trainer, after step N, touches
    ``WAMKIT_PAUSE_FILE`` and waits for a stop signal (at most ``timeout`` s), so the run stops after
    exactly that step however fast or slow the machine is. Unset (every real run): nothing."""
    want = os.environ.get(PAUSE_AFTER_STEP)
    if not want or int(want) != step or int(os.environ.get(PAUSE_RANK, rank)) != rank:
        return
    if os.environ.get(PAUSE_FILE):
        open(os.environ[PAUSE_FILE], "a").close()
    deadline = time.monotonic() + timeout
    while stop.signum is None and time.monotonic() < deadline:
        time.sleep(0.02)
