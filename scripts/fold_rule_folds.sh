#!/usr/bin/env bash
# Chooses what K folds make of the training flights (`train --cross-validate K
# --fold-rule`) on folds of the standard split's training flights, never on a
# test flight. An honest held-out error of a model made of folds needs folds
# inside the folds: each training flight in turn is left out, the other five
# are cross-validated (`--cross-validate 5`) and made into a model by each rule,
#   refit-median-epoch  each seed trained again on the five for the median of its folds' epochs
#   ensemble            each seed's five fold models, predicting their mean
# and both are evaluated on the flight left out (`evaluate --split all`, the
# network alone with the ground-truth attitude, and `--fuse ekf` from the true
# state). It prints each rule's mean over the six flights left out. The rule,
# fixed before measuring: the ensemble is chosen where its mean network-only
# RTE(5 s) is more than 1% below the refit's; otherwise the refit, the
# smaller model file.
#
# usage: scripts/fold_rule_folds.sh [DATA_DIR]
#   DATA_DIR  EuRoC sequences as folders (default $EUROC_DIR, else ../shared/data/euroc)
# env: SEEDS (default 42,43), MODELS (default "kan mlp"), MAX_EPOCHS (default 30),
#      PATIENCE (default 5), OUT (work folder, default fold-rule-folds), KANODO (the binary)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-${EUROC_DIR:-../shared/data/euroc}}
OUT=${OUT:-fold-rule-folds}
SEEDS=${SEEDS:-42,43}
MODELS=${MODELS:-kan mlp}
MAX_EPOCHS=${MAX_EPOCHS:-30}
PATIENCE=${PATIENCE:-5}
KANODO=${KANODO:-target/release/kanodo}
TRAIN=(MH_01_easy MH_03_medium MH_05_difficult V1_02_medium V2_01_easy V2_03_difficult)
RULES=(refit-median-epoch ensemble)
BODY=(--features body-history --target body-velocity --history 1s)

[[ -x "$KANODO" ]] || cargo build --release --locked --quiet
mkdir -p "$OUT"
for s in "${TRAIN[@]}"; do
  [[ -d "$DATA/$s/mav0" ]] || { echo "$DATA/$s: missing; the folds need every training flight" >&2; exit 1; }
  [[ -f "$OUT/$s.mcap" ]] || "$KANODO" --quiet convert "$DATA/$s" "$OUT/$s.mcap" >&2
done
for held in "${TRAIN[@]}"; do
  others=()
  for s in "${TRAIN[@]}"; do [[ "$s" == "$held" ]] || others+=("$OUT/$s.mcap"); done
  for rule in "${RULES[@]}"; do
    tested="$OUT/$held.$rule.mcap"
    cp "$OUT/$held.mcap" "$tested"
    for m in $MODELS; do
      "$KANODO" --quiet train --model "$m" "${BODY[@]}" --seeds "$SEEDS" --max-epochs "$MAX_EPOCHS" \
        --patience "$PATIENCE" --variance-head --cross-validate 5 --fold-rule "$rule" \
        --model-out "$OUT/$m.without-$held.$rule.json" "${others[@]}" >&2
      "$KANODO" --quiet evaluate "$tested" --weights "$OUT/$m.without-$held.$rule.json" --split all --model "$m" \
        "${BODY[@]}" --seeds "$SEEDS" --fuse ekf >/dev/null
    done
    "$KANODO" summary --json "$tested" > "$OUT/$held.$rule.json"
    rm "$tested"
  done
done

python3 - "$OUT" "$MODELS" "${TRAIN[@]}" <<'PY'
import json, statistics, sys
out, models, flights = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
rules = ("refit-median-epoch", "ensemble")
def seeds(entry):
    return entry.get("seeds") or [entry]
def mean_over_seeds(entry, pick):
    return statistics.mean(pick(r) for r in seeds(entry))
print(f"each training flight left out in turn, the model made of the other five's folds (mean of {len(flights)} flights, of the seeds)")
print(f"{'model':<6} {'rule':<19} {'RTE5s m':>8} {'ATE m':>7} {'vel m/s':>8} {'within 1σ':>10} {'fused RTE5s m':>14} {'fused ATE m':>12}")
for model in models:
    rte = {}
    for rule in rules:
        per = []
        for f in flights:
            doc = json.load(open(f"{out}/{f}.{rule}.json"))
            net = next(r for r in doc["models"] if r["name"] == model)
            fused = next(r for r in doc["fused"] if r["name"] == f"{model}_ekf")
            per.append((
                mean_over_seeds(net, lambda r: r["metrics"]["chained"]["rte_5s_m"]),
                mean_over_seeds(net, lambda r: r["metrics"]["chained"]["ate_m"]),
                mean_over_seeds(net, lambda r: r["metrics"]["velocity_rmse_mps"]),
                mean_over_seeds(net, lambda r: statistics.mean(r["metrics"]["velocity_within_1sigma"])),
                mean_over_seeds(fused, lambda r: r["metrics"]["chained"]["rte_5s_m"]),
                mean_over_seeds(fused, lambda r: r["metrics"]["chained"]["ate_m"]),
            ))
        row = [statistics.mean(v) for v in zip(*per)]
        rte[rule] = row[0]
        print(f"{model:<6} {rule:<19} {row[0]:8.3f} {row[1]:7.3f} {row[2]:8.3f} {100 * row[3]:9.0f}% {row[4]:14.3f} {row[5]:12.3f}")
    chosen = "ensemble" if rte["ensemble"] < 0.99 * rte["refit-median-epoch"] else "refit-median-epoch"
    print(f"{model}: chosen --fold-rule {chosen} (network-only RTE(5 s) {rte['ensemble']:.3f} m ensemble, "
          f"{rte['refit-median-epoch']:.3f} m refit)")
PY
