#!/usr/bin/env bash
# The model inside kanodo's binary, models/euroc-imu0.json, which
# `kanodo odometry` runs without --weights: a body-velocity KAN (body-history
# features, 1 s of history, a variance head) trained on all six EuRoC training
# flights of the standard split, selected without holding any of them back:
# six folds, each trained on five flights and early-stopped on the sixth
# (`train --cross-validate 6`), choose the epoch count (the median of their
# selected epochs), and the refit on every flight trains for it; the folds'
# errors on their held-out flights give the filter's measurement noise and
# calibrate the variance head's 1σ. No test flight is used. Seed 42, at most
# 30 epochs, stopping after 5 without a validation gain. The model file
# records every recording it learned from by content (provenance), so
# evaluate and odometry mark results on them in-sample.
#
# usage: scripts/pretrain.sh [DATA_DIR] [OUT]
#   DATA_DIR  EuRoC sequences as folders (default $EUROC_DIR, else ../shared/data/euroc)
#   OUT       the model file to write (default models/euroc-imu0.json)
# env: WORK (folder for the converted flights, default a temporary one), KANODO (the binary)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-${EUROC_DIR:-../shared/data/euroc}}
OUT=${2:-models/euroc-imu0.json}
KANODO=${KANODO:-target/release/kanodo}
TRAIN=(MH_01_easy MH_03_medium MH_05_difficult V1_02_medium V2_01_easy V2_03_difficult)
[[ -x "$KANODO" ]] || cargo build --release --locked --quiet
WORK=${WORK:-$(mktemp -d)}
mkdir -p "$WORK"
converted() {
  local dir="$DATA/$1" mcap="$WORK/$1.mcap" gt=()
  [[ -d "$dir/mav0" ]] || { echo "pretrain: $dir/mav0 is missing: every training flight is needed" >&2; exit 1; }
  [[ -f "$dir/groundtruth.tum" ]] && gt=(--groundtruth "$dir/groundtruth.tum")
  [[ -f "$mcap" ]] || "$KANODO" --quiet convert "$dir" "$mcap" --no-images "${gt[@]}" >&2
  echo "$mcap"
}
train=()
for s in "${TRAIN[@]}"; do train+=("$(converted "$s")"); done
"$KANODO" --quiet train --model kan --features body-history --target body-velocity --history 1s \
  --variance-head --seed 42 --max-epochs 30 --patience 5 \
  --cross-validate "${#train[@]}" --model-out "$OUT" "${train[@]}"
