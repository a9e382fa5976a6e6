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


# --------------------------------------------------------------------------- the fast subset
# `make test-fast` runs `-m "not slow"`. A test is slow when its last recorded time (setup + call +
# teardown, tests/durations.json, refreshed by `make durations`) is at least SLOW_S, when it reads a
# module- or session-scoped fixture of the tests (datasets, trained runs: their set-up is the cost),
# or — not recorded yet — when its source launches a process or trains.
import inspect  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

DURATIONS = Path(__file__).with_name("durations.json")
SLOW_S = 1.0
_LAUNCHES = re.compile(r"subprocess\.|Popen|\bWAMKIT\b|pytester|Trainer\(|\btrain\(|\bevaluate\(|_run\(|run_cli")
_CHEAP_SHARED = {"reg"}  # shared fixtures that cost nothing to set up


def pytest_addoption(parser):
    parser.addoption("--record-durations", action="store_true",
                     help=f"write each test's time to {DURATIONS.name} (what marks the slow ones)")


def _shared_fixtures(item) -> set[str]:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return set()
    out = set()
    for name in info.names_closure:
        defs = info.name2fixturedefs.get(name) or ()
        if any(d.scope in ("module", "session", "package") and d.baseid.startswith("tests") for d in defs):
            out.add(name)
    return out - _CHEAP_SHARED


def _looks_slow(item) -> bool:
    try:
        return bool(_LAUNCHES.search(inspect.getsource(item.function)))
    except (OSError, TypeError):
        return True


def pytest_collection_modifyitems(config, items):
    known = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    for item in items:
        took = known.get(item.nodeid)
        if _shared_fixtures(item) or (took >= SLOW_S if took is not None else _looks_slow(item)):
            item.add_marker(pytest.mark.slow)


_times: dict[str, float] = {}


def pytest_runtest_logreport(report):
    _times[report.nodeid] = _times.get(report.nodeid, 0.0) + report.duration


def pytest_sessionfinish(session):
    if session.config.getoption("--record-durations") and not hasattr(session.config, "workerinput"):
        DURATIONS.write_text(json.dumps({k: round(v, 3) for k, v in sorted(_times.items())}, indent=0) + "\n")
