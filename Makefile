# The two commands of the README. Both set everything up first (scripts/setup.sh).
PY := .venv/bin/python
export HF_HUB_OFFLINE := 1

.PHONY: setup demo test test-fast durations lock

setup:
	@bash scripts/setup.sh

demo: setup
	.venv/bin/wamkit train --preset mt-wam

# the suite runs on TEST_WORKERS pytest-xdist processes, one test file per process at a time
# (module fixtures are built once); tests/conftest.py gives each one torch thread
TEST_WORKERS ?= 2

test: setup
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-fast: setup  ## the inner loop: tests not marked slow (see tests/conftest.py), about 2 minutes
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

durations: setup  ## the whole suite, recording each test's time into tests/durations.json (what marks the slow ones)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --record-durations

lock:  ## re-resolve the pinned versions into requirements.lock
	rm -rf /tmp/wamkit-lock && python3.12 -m venv /tmp/wamkit-lock
	/tmp/wamkit-lock/bin/pip install -q -e '.[sim,libero,pretrained,peers,serve,test]'
	/tmp/wamkit-lock/bin/pip freeze --exclude-editable | sed '1i # Pinned, mutually compatible versions for Python 3.12 (resolved with lerobot[dataset]==0.6.1).\n# Regenerate: make lock' > requirements.lock
