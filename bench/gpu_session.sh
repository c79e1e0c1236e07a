#!/usr/bin/env bash
# One GPU lease, everything the RESULTS need that is not the sweep: the model at the paper sizes,
# the cascade against the single-stage model, and short paper-preset training runs with their
# learning curves. Results land in $OUT (at most 8 files, flat). Run from the repository root
# after warp-lang is importable: `bash bench/gpu_session.sh`.
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c "import torch, warp; print(torch.__version__, warp.__version__)"; } > "$OUT/gpu.txt" 2>&1
timeout "${MODEL_S:-150}" python3 bench/gpu_model.py --iters 10 --warmup 3 > "$OUT/gpu_model.txt" 2>&1
[ -f bench/gpu_cascade.py ] && timeout "${CASCADE_S:-80}" python3 bench/gpu_cascade.py > "$OUT/gpu_cascade.txt" 2>&1
for preset in paper-erp paper-cube; do
  timeout "${TRAIN_S:-150}" python3 -m fova_warp.train --preset "$preset" --no-eval \
    --set train.max_minutes="${TRAIN_MIN:-1.5}" --set train.log_every=5 --set data.cache=/tmp/data_cache \
    --set runs_dir=/tmp/runs --set name="$preset" >> "$OUT/train.txt" 2>&1
done
for f in /tmp/runs/*/tb/events.out.tfevents.*; do
  [ -f "$f" ] && cp "$f" "$OUT/$(basename "$(dirname "$(dirname "$f")")").tfevents"
done
ls -la "$OUT"
