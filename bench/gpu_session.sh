#!/usr/bin/env bash
# One phase of a GPU lease; results land flat in $OUT. Run from the repository root after
# warp-lang is importable: `bash bench/gpu_session.sh PHASE`.
#   perf     the CUDA-only tests, the model at the paper sizes (eager, folded, CUDA graphs) and
#            the sweep against the naive torch sweep with its kernel variants;
#   methods  the comparison of the paper's Table 2 (python -m fova_warp.compare) on the embedded
#            benchmark, and the cascade's speed against the single-stage model; METHODS="a b"
#            runs a part of the table (join the parts' compare.json with compare --merge);
#   train    short paper-preset training runs (learning curves, steps/s, memory) and the ERA
#            ablation of the small preset;
#   learn    the small preset at longer budgets and higher canonical resolutions, evaluated
#            zero-shot: LEARN="name:overrides;..." (overrides comma-separated key=value).
# Time limits per step come from the environment (defaults fit a 10-minute call).
set -u
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
phase=${1:-perf}
{ date -u; nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv; python3 -c "import torch, warp; print(torch.__version__, warp.__version__)"; } > "$OUT/gpu-$phase.txt" 2>&1
keep_tb() {
  for f in /tmp/runs/*/tb/events.out.tfevents.*; do
    [ -f "$f" ] && cp "$f" "$OUT/$(basename "$(dirname "$(dirname "$f")")").tfevents"
  done
}
case "$phase" in
  perf)
    timeout "${TESTS_S:-120}" python3 -m pytest -q -rs tests/test_graphs.py tests/test_cameras.py -k "graph or cuda" > "$OUT/tests.txt" 2>&1
    timeout "${MODEL_S:-240}" python3 bench/gpu_model.py --iters 10 --warmup 3 --batches 1 2 --budget-s 200 > "$OUT/gpu_model.txt" 2>&1
    timeout "${SWEEP_S:-180}" python3 bench/gpu_sweep.py --variants > "$OUT/gpu_sweep.txt" 2>&1
    ;;
  methods)
    timeout "${COMPARE_S:-450}" python3 -m fova_warp.compare --device cuda --budget-steps "${STEPS:-1500}" \
      --size "${SIZE:-medium}" --set train.normalise_baseline=false ${METHODS:+--methods $METHODS} \
      --runs-dir /tmp/runs --set data.cache=/tmp/data_cache > "$OUT/compare.txt" 2>&1
    cp /tmp/runs/compare-*/compare.{md,json} "$OUT/" 2>/dev/null
    timeout "${CASCADE_S:-80}" python3 bench/gpu_cascade.py > "$OUT/gpu_cascade.txt" 2>&1
    ;;
  train)
    for preset in paper-erp paper-cube; do
      graphs=false; [ "$preset" = paper-erp ] && graphs=true
      timeout "${TRAIN_S:-150}" python3 -m fova_warp.train --preset "$preset" --no-eval \
        --set train.max_minutes="${TRAIN_MIN:-1.5}" --set train.log_every=5 --set data.cache=/tmp/data_cache \
        --set train.cuda_graphs=$graphs --set runs_dir=/tmp/runs --set name="$preset" >> "$OUT/train.txt" 2>&1
    done
    keep_tb
    ;;
  ablation)
    timeout "${ABLATION_S:-540}" python3 -m fova_warp.train --ablation era --seeds 0 1 \
      --set train.max_minutes=null --set train.steps="${STEPS:-3000}" --set data.cache=/tmp/data_cache \
      --set runs_dir=/tmp/runs > "$OUT/ablation.txt" 2>&1
    cp /tmp/runs/ablation-*/*.md "$OUT/" 2>/dev/null
    keep_tb
    ;;
  learn)
    default="erp128x256:;erp256x512:model.height=256,model.width=512;cube128:model.canonical=cube,model.height=128,model.width=128"
    IFS=';' read -ra runs <<< "${LEARN:-$default}"
    for spec in "${runs[@]}"; do
      name=${spec%%:*}; sets=()
      IFS=',' read -ra kvs <<< "${spec#*:}"
      for kv in "${kvs[@]}"; do [ -n "$kv" ] && sets+=(--set "$kv"); done
      timeout "${LEARN_S:-240}" python3 -m fova_warp.train --set train.steps="${STEPS:-2000}" --set train.max_minutes=null \
        --set data.cache=/tmp/data_cache --set runs_dir=/tmp/runs --set name="$name" "${sets[@]}" >> "$OUT/learn.txt" 2>&1
      cp /tmp/runs/"$name"-*/report.md "$OUT/$name-report.md" 2>/dev/null
    done
    keep_tb
    ;;
  *)
    echo "unknown phase $phase (perf, methods, train, ablation, learn)" >&2
    exit 2
    ;;
esac
ls -la "$OUT"
