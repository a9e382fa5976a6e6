#!/usr/bin/env bash
# The GPU check of issue 12 in one go (<= 10 min on one H100): see benchmarks/gpu_check.py.
# The device machine has no network: it uses the Python there (PYTHON, default python3), which
# needs torch, pydantic, pluggy, pyyaml and safetensors; wamkit runs from this checkout.
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-python3}"
"$PY" -c "import torch, pydantic, pluggy, yaml, safetensors; print('torch', torch.__version__, 'cuda', torch.cuda.is_available())"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" timeout 540 "$PY" benchmarks/gpu_check.py
PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" timeout 60 "$PY" -m pytest -q tests/test_cuda.py -p no:cacheprovider || true
