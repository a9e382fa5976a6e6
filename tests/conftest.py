"""Shared test set-up.

Under pytest-xdist (``-n 2``, README's test command) each worker runs its in-process torch work
on one thread, so two workers do not oversubscribe a 2-core machine. Subprocesses that tests
launch keep the default thread policy of ``wamkit.runtime.threads``.
"""

import os

pytest_plugins = ["pytester"]

if int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    import torch

    torch.set_num_threads(1)
