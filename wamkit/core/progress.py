"""How a long loop reports its advance, so that whoever runs it can show it and pace it.

A component with a loop the user waits on (a codec fit, a teacher pass) takes a
:class:`Progress` and calls ``progress.update(n, **info)`` after each ``n`` units of work, from the
thread that does the work. This base does nothing. The runtime's
:class:`wamkit.runtime.progress.PhaseProgress` draws a progress bar with rate and ETA and, at
each update, lets the process's thread governor (:mod:`wamkit.runtime.threads`) adapt the torch
threads to the cores the machine gives it — the same policy the training loop follows.
"""

from __future__ import annotations

from typing import Any


class Progress:
    """A loop's progress sink; the default shows nothing and paces nothing."""

    def update(self, n: int = 1, **info: Any) -> None:
        """``n`` more units done; ``info``: figures to show beside the bar (a loss, a PSNR)."""

    def close(self) -> None:
        """The loop ended (also when it failed)."""

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
