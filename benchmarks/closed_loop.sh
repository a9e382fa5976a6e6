#!/usr/bin/env bash
# Closed-loop results (docs/results.md): every policy through the same harness, the clean scene
# (5 demo tasks x 10 episodes) and the robustness suite (7 axes x levels 1 and 3, 3 episodes per
# task and cell), then the table. Resumable: rerun to finish an interrupted evaluation.
#
#   benchmarks/closed_loop.sh [NAME=CHECKPOINT ...]
#
# Default policies: the default-budget runs in runs/results/ (`wamkit train --preset fast-wam|mt-wam
# --set train.run_dir=runs/results`, and the same with `--set train.seed=1 --set train.name=<preset>-s1`)
# and the lerobot peers (`scripts/train_peers.py --policy act|diffusion`). The table pools the two
# training seeds of each wamkit preset (pass NAME=DIR1,DIR2 to results_table.py).
set -euo pipefail
cd "$(dirname "$0")/.."
W=.venv/bin/wamkit
OUT=runs/results/eval
POLICIES=("$@")
if [ ${#POLICIES[@]} -eq 0 ]; then
  POLICIES=(fast-wam=runs/results/fast-wam fast-wam-s1=runs/results/fast-wam-s1 mt-wam=runs/results/mt-wam
            mt-wam-s1=runs/results/mt-wam-s1 act=runs/peers/act diffusion=runs/peers/diffusion)
fi
COMMON=(--max-steps 150 --workers 2 --threads 1 --videos 1)
args=()
for p in "${POLICIES[@]}"; do
  name=${p%%=*}; ckpt=${p#*=}
  $W eval --checkpoint "$ckpt" --episodes 10 "${COMMON[@]}" --out "$OUT/$name" | tail -n 2
  $W eval --checkpoint "$ckpt" --suite robustness --levels 1 3 --episodes 3 "${COMMON[@]}" --out "$OUT/$name" | tail -n 2
  args+=("$name=$OUT/$name")
done
if [ $# -eq 0 ]; then
  args=(fast-wam=$OUT/fast-wam,$OUT/fast-wam-s1 mt-wam=$OUT/mt-wam,$OUT/mt-wam-s1 act=$OUT/act diffusion=$OUT/diffusion)
fi
.venv/bin/python benchmarks/results_table.py "${args[@]}"
