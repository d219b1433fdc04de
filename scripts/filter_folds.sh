#!/usr/bin/env bash
# Chooses the filter's gyro settings on folds of the standard split's
# training flights, never on a test flight: each training flight in turn is
# left out, a KAN is trained on the other five (`train --cross-validate 5
# --model-out`, as scripts/standard_split.sh FOLDS=5 trains), and the held-out
# flight is run through the error-state EKF (`evaluate --split all --fuse ekf`,
# started from the true state, or as INIT says) with every combination of
#   --gyro raw|calibrated        the raw gyro, or the model's learned calibration
#   --hold-gyro-bias none|z|xyz  the gyro-bias axes velocity updates leave alone
# It prints each combination's mean over the six held-out flights. The rule,
# fixed before measuring: the lowest mean RTE(5 s) wins; a combination within
# 1% of it that holds fewer axes, or uses the raw gyro, wins over it.
#
# usage: scripts/filter_folds.sh [DATA_DIR]
#   DATA_DIR  EuRoC sequences as folders (default $EUROC_DIR, else ../shared/data/euroc)
# env: SEEDS (default 42), MODEL (default kan), MAX_EPOCHS (default 30), PATIENCE (default 5),
#      INIT (the filter's start: truth, or auto as `kanodo odometry` starts; default truth),
#      OUT (work folder, default filter-folds), KANODO (the binary)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-${EUROC_DIR:-../shared/data/euroc}}
OUT=${OUT:-filter-folds}
SEEDS=${SEEDS:-42}
MODEL=${MODEL:-kan}
MAX_EPOCHS=${MAX_EPOCHS:-30}
PATIENCE=${PATIENCE:-5}
INIT=${INIT:-truth}
KANODO=${KANODO:-target/release/kanodo}
TRAIN=(MH_01_easy MH_03_medium MH_05_difficult V1_02_medium V2_01_easy V2_03_difficult)
BODY=(--features body-history --target body-velocity --history 1s)

[[ -x "$KANODO" ]] || cargo build --release --locked --quiet
mkdir -p "$OUT"
for s in "${TRAIN[@]}"; do
  [[ -d "$DATA/$s/mav0" ]] || { echo "$DATA/$s: missing; the folds need every training flight" >&2; exit 1; }
  if [[ ! -f "$OUT/$s.mcap" ]]; then
    gt=()
    [[ -f "$DATA/$s/groundtruth.tum" ]] && gt=(--groundtruth "$DATA/$s/groundtruth.tum")
    "$KANODO" --quiet convert "$DATA/$s" "$OUT/$s.mcap" "${gt[@]}" >&2
  fi
done
for held in "${TRAIN[@]}"; do
  others=()
  for s in "${TRAIN[@]}"; do [[ "$s" == "$held" ]] || others+=("$OUT/$s.mcap"); done
  "$KANODO" --quiet train --model "$MODEL" "${BODY[@]}" --seeds "$SEEDS" --max-epochs "$MAX_EPOCHS" \
    --patience "$PATIENCE" --variance-head --cross-validate 5 --model-out "$OUT/without-$held.json" "${others[@]}" >&2
  for gyro in raw calibrated; do
    for hold in none z xyz; do
      tested="$OUT/$held.$INIT.$gyro.$hold.mcap"
      cp "$OUT/$held.mcap" "$tested"
      "$KANODO" --quiet evaluate "$tested" --weights "$OUT/without-$held.json" --split all --model "$MODEL" \
        "${BODY[@]}" --seeds "$SEEDS" --fuse ekf --init "$INIT" --gyro "$gyro" --hold-gyro-bias "$hold" >/dev/null
      "$KANODO" summary --json "$tested" > "$OUT/$held.$INIT.$gyro.$hold.json"
      rm "$tested"
    done
  done
done

python3 - "$OUT" "$MODEL" "$INIT" "${TRAIN[@]}" <<'PY'
import json, statistics, sys
out, model, init, flights = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
rows = {}
for gyro in ("raw", "calibrated"):
    for hold in ("none", "z", "xyz"):
        per = []
        for f in flights:
            doc = json.load(open(f"{out}/{f}.{init}.{gyro}.{hold}.json"))
            row = next(r for r in doc["fused"] if r["name"] == f"{model}_ekf")
            m, a = row["metrics"]["chained"], row["attitude"]
            per.append((m["rte_5s_m"], m["ate_m"], row["metrics"]["velocity_rmse_mps"],
                        abs(a["yaw_drift_deg_per_min"]), a["roll_pitch_rmse_deg"], a["orientation_rmse_deg"]))
        rows[(gyro, hold)] = [statistics.mean(v) for v in zip(*per)]
print(f"{model}_ekf on each training flight held out in turn (mean of {len(flights)}), started from {init}:")
print(f"{'gyro':<11} {'held':<5} {'RTE5s m':>8} {'ATE m':>7} {'vel m/s':>8} {'|yaw drift| deg/min':>20} "
      f"{'tilt deg':>9} {'orientation deg':>16}")
for (gyro, hold), (rte, ate, vel, yaw, tilt, whole) in rows.items():
    print(f"{gyro:<11} {hold:<5} {rte:8.3f} {ate:7.3f} {vel:8.3f} {yaw:20.2f} {tilt:9.2f} {whole:16.2f}")
best = min(rows.values(), key=lambda v: v[0])[0]
# The rule: the simplest combination within 1% of the lowest RTE(5 s).
simplest = [(g, h) for g in ("raw", "calibrated") for h in ("none", "z", "xyz")]
order = sorted(simplest, key=lambda k: ({"none": 0, "z": 1, "xyz": 2}[k[1]], k[0] != "raw"))
chosen = next(k for k in order if rows[k][0] <= best * 1.01)
print(f"chosen: --gyro {chosen[0]} --hold-gyro-bias {chosen[1]} (RTE(5 s) {rows[chosen][0]:.3f} m; lowest {best:.3f} m)")
PY
