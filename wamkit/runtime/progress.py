"""Progress of the phases a user waits on — the demo dataset build, the codec fit, the teachers'
cache, evaluation — shown like training's (a bar with rate and ETA on stderr) and paced by the
same thread policy (:mod:`wamkit.runtime.threads`)."""

from __future__ import annotations

import sys
from typing import Any, Callable

from wamkit.core.progress import Progress
from wamkit.runtime import threads


class PhaseProgress(Progress):
    """A tqdm bar for ``total`` units of ``desc`` that also steps the process's thread governor
    (:func:`wamkit.runtime.threads.governor`) at every update; a change of threads is said in
    one line through ``log``. ``show=False``: no bar (the governor still paces)."""

    def __init__(self, desc: str, total: int, unit: str = "step", show: bool = True,
                 log: Callable[[str], None] | None = None) -> None:
        from tqdm import tqdm

        self.desc = desc
        self.bar = tqdm(total=total, desc=desc, unit=unit, dynamic_ncols=True, file=sys.stderr, mininterval=1.0,
                        disable=not show)
        self.log = log
        self.governor = threads.governor()

    def update(self, n: int = 1, **info: Any) -> None:
        self.bar.update(n)
        if info:
            self.bar.set_postfix({k: f"{v:.4g}" if isinstance(v, float) else v for k, v in info.items()}, refresh=False)
        if self.governor is not None and (now := self.governor.step()) is not None and self.log is not None:
            self.log(f"threads: {now} during the {self.desc} (adaptive)")

    def close(self) -> None:
        self.bar.close()
