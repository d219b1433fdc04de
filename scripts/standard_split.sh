#!/usr/bin/env bash
# The standard EuRoC split (Brossard et al. 2020, used by AirIMU and AirIO) on
# whichever of its sequences are present: train the MLP and the KAN on the
# training sequences (body-history features, body-velocity target, one
# training per seed), test each zero-shot on every test sequence as a whole
# (`evaluate --split all`), and print one table with the baselines. Each
# model is also fused with the IMU by the error-state EKF (`--fuse ekf`,
# started from the true state, no ground truth after it), beside the IMU alone
# in the same filter (imu_ekf); FUSE=0 leaves the filter out.
#
# Selection keeps every training flight: by default one fold per training
# flight present, each early-stopped on the flight it leaves out, the folds'
# held-out errors its noise model and 1σ calibration. The folds then make
# each seed's model by the rule scripts/fold_rule_folds.sh chose for that
# model on folds inside the training folds: the KAN keeps its fold models as
# one ensemble (`ensemble`: every flight is trained on by all members but one,
# and nothing trains again), the MLP is refit on every training flight for
# the median of its folds' selected epochs (`refit-median-epoch`). With FOLDS="" it holds
# out whole flights instead, never trained on (VAL: one flight per room type
# that has more than one training flight), which select each seed's epoch and
# calibrate the 1σ and are evaluated like the test flights, as (val) rows.
#
# usage: scripts/standard_split.sh [DATA_DIR]
#   DATA_DIR  EuRoC sequences as folders (default $EUROC_DIR, else ../shared/data/euroc);
#             sequences missing there are taken from fixtures/euroc/ when bundled.
# env: SEEDS (default 42,43,44,45,46), MAX_EPOCHS (default 30), PATIENCE (default 5: stop after
#      that many epochs without a validation gain, keeping the best epoch), MODELS (default "mlp kan"),
#      DESIGN (direct or linear-residual, default direct; see `kanodo train --help`),
#      FUSE (1: also the EKF rows, default 1),
#      VAL (held-out validation flights, default "MH_05_difficult V2_03_difficult"; VAL="" validates
#           on the last 20% of each training flight instead),
#      VARIANCE (1: train a variance head, whose 1σ coverage the table shows, default 1),
#      FOLDS (K: select on K folds of whole training flights, `kanodo train --cross-validate K
#             --model-out`; VAL is then ignored and no (val) rows are printed; default: one fold per
#             training flight present, where there are at least two; FOLDS="" selects on VAL),
#      FOLD_RULE (what the folds make of every model: refit-median-epoch or ensemble; default: the
#                 rule chosen per model, see above),
#      OUT (work folder, default standard-split), KANODO (the binary).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-${EUROC_DIR:-../shared/data/euroc}}
OUT=${OUT:-standard-split}
SEEDS=${SEEDS:-42,43,44,45,46}
MAX_EPOCHS=${MAX_EPOCHS:-30}
PATIENCE=${PATIENCE:-5}
MODELS=${MODELS:-mlp kan}
DESIGN=${DESIGN:-direct}
FUSE=${FUSE:-1}
VAL=${VAL-MH_05_difficult V2_03_difficult}
VARIANCE=${VARIANCE:-1}
FOLDS=${FOLDS-every}
FOLD_RULE=${FOLD_RULE:-}
# The rule scripts/fold_rule_folds.sh chose for each model (FOLD_RULE overrides it).
fold_rule() {
  if [[ -n "$FOLD_RULE" ]]; then echo "$FOLD_RULE"
  elif [[ "$1" == kan ]]; then echo ensemble
  else echo refit-median-epoch; fi
}
KANODO=${KANODO:-target/release/kanodo}
TRAIN=(MH_01_easy MH_03_medium MH_05_difficult V1_02_medium V2_01_easy V2_03_difficult)
TEST=(MH_02_easy MH_04_difficult V1_01_easy V1_03_difficult V2_02_medium)
BODY=(--features body-history --target body-velocity --history 1s)
FUSED=()
[[ "$FUSE" == 1 ]] && FUSED=(--fuse ekf)
HEAD=()
[[ "$VARIANCE" == 1 ]] && HEAD=(--variance-head)

[[ -x "$KANODO" ]] || cargo build --release --locked --quiet
mkdir -p "$OUT"

# Prints the folder holding sequence $1, unpacking a bundled fixture if needed; nothing if absent.
sequence_dir() {
  if [[ -d "$DATA/$1/mav0" ]]; then
    echo "$DATA/$1"
  elif [[ -d "fixtures/euroc/$1" ]] && command -v zstd >/dev/null; then
    local dest="$OUT/fixtures/$1"
    if [[ ! -d "$dest/mav0" ]]; then
      (cd "fixtures/euroc/$1" && find . -name '*.zst' -print0) | while IFS= read -r -d '' f; do
        mkdir -p "$dest/$(dirname "$f")"
        zstd -q -d -f "fixtures/euroc/$1/$f" -o "$dest/${f%.zst}"
      done
    fi
    echo "$dest"
  fi
}

# Converts sequence $1 into $OUT/$1.mcap (kept between runs); prints the path, nothing if absent.
converted() {
  local dir mcap="$OUT/$1.mcap"
  dir=$(sequence_dir "$1")
  [[ -n "$dir" ]] || return 0
  if [[ ! -f "$mcap" ]]; then
    local gt=()
    [[ -f "$dir/groundtruth.tum" ]] && gt=(--groundtruth "$dir/groundtruth.tum")
    "$KANODO" --quiet convert "$dir" "$mcap" "${gt[@]}" >&2
  fi
  echo "$mcap"
}

is_val() { [[ " $VAL " == *" $1 "* ]]; }
train_files=()
val_files=()
val_names=()
all_train_files=()
for s in "${TRAIN[@]}"; do
  f=$(converted "$s")
  [[ -n "$f" ]] || continue
  all_train_files+=("$f")
  if is_val "$s"; then val_files+=("$f"); val_names+=("$s"); else train_files+=("$f"); fi
done
if [[ "$FOLDS" == every ]]; then
  if (( ${#all_train_files[@]} >= 2 )); then FOLDS=${#all_train_files[@]}; else FOLDS=""; fi
fi
test_names=()
for s in "${TEST[@]}"; do f=$(converted "$s"); [[ -n "$f" ]] && test_names+=("$s"); done
(( ${#train_files[@]} > 0 )) || { echo "no training sequence of the standard split in $DATA" >&2; exit 1; }
(( ${#test_names[@]} > 0 )) || { echo "no test sequence of the standard split in $DATA" >&2; exit 1; }
VALIDATION=()
if [[ -n "$FOLDS" ]]; then
  echo "training on every flight, selecting on $FOLDS folds of them: ${all_train_files[*]}" >&2
else
  echo "training on: ${train_files[*]}" >&2
fi
if [[ -z "$FOLDS" ]] && (( ${#val_files[@]} > 0 )); then
  echo "validating on (held out): ${val_files[*]}" >&2
  VALIDATION=(--val-sequences "$(IFS=,; echo "${val_files[*]}")")
fi
if [[ -n "$FOLDS" ]]; then
  # Every training flight is trained on; the folds select.
  val_names=()
  for m in $MODELS; do
    "$KANODO" --quiet train --model "$m" "${BODY[@]}" --seeds "$SEEDS" --max-epochs "$MAX_EPOCHS" --patience "$PATIENCE" \
      --design "$DESIGN" "${HEAD[@]}" --cross-validate "$FOLDS" --fold-rule "$(fold_rule "$m")" \
      --model-out "$OUT/$m.json" "${all_train_files[@]}" >&2
  done
else
  for m in $MODELS; do
    "$KANODO" --quiet train --model "$m" "${BODY[@]}" --seeds "$SEEDS" --max-epochs "$MAX_EPOCHS" --patience "$PATIENCE" \
      --design "$DESIGN" "${HEAD[@]}" "${VALIDATION[@]}" \
      --model-out "$OUT/$m.json" "${train_files[@]}" >&2
  done
fi
for s in "${test_names[@]}" "${val_names[@]}"; do
  cp "$OUT/$s.mcap" "$OUT/$s.tested.mcap"
  for m in $MODELS; do
    "$KANODO" --quiet evaluate "$OUT/$s.tested.mcap" --weights "$OUT/$m.json" --split all --model "$m" \
      "${BODY[@]}" --seeds "$SEEDS" "${FUSED[@]}" >/dev/null
  done
  "$KANODO" summary --json "$OUT/$s.tested.mcap" > "$OUT/$s.summary.json"
done

python3 - "$OUT" "${#test_names[@]}" "${test_names[@]}" "${val_names[@]}" <<'PY'
import json, statistics, sys
out, tests = sys.argv[1], int(sys.argv[2])
names = sys.argv[3:]
held_out = set(names[tests:])
def cell(entry, pick):
    runs = entry.get("seeds") or [entry]
    values = [pick(r["metrics"]) for r in runs]
    if any(v is None for v in values):
        return "-"
    if len(values) == 1:
        return f"{values[0]:.4f}"
    return f"{statistics.mean(values):.4f}±{statistics.pstdev(values):.4f}"
cols = [("dRMSE m", lambda m: m["chained"]["drmse_m"]), ("RTE1s m", lambda m: m["chained"].get("rte_1s_m")),
        ("RTE5s m", lambda m: m["chained"].get("rte_5s_m")), ("ATE m", lambda m: m["chained"].get("ate_m")),
        ("vel m/s", lambda m: m.get("velocity_rmse_mps"))]
def coverage(entry):
    runs = entry.get("seeds") or [entry]
    shares = [r["metrics"].get("velocity_within_1sigma") for r in runs]
    if any(s is None for s in shares):
        return ""
    mean = [100 * statistics.mean(s[a] for s in shares) for a in range(3)]
    return "  within 1σ x/y/z " + "/".join(f"{v:.0f}" for v in mean) + "%"
print(f"{'sequence':<22} {'predictor':<15}" + "".join(f" {c:>16}" for c, _ in cols))
for name in names:
    summary = json.load(open(f"{out}/{name}.summary.json"))
    label = f"{name} (val)" if name in held_out else name
    for entry in summary["models"] + [b for b in summary["baselines"] if b["name"] != "dead_reckoning"]:
        params = f"  {entry['params']['trainable']} parameters" if entry.get("params") else ""
        print(f"{label:<22} {entry['name']:<15}" + "".join(f" {cell(entry, p):>16}" for _, p in cols) + coverage(entry) + params)
    for entry in summary.get("fused", []):
        runs = entry.get("seeds") or [entry]
        attitude = lambda key: statistics.mean(r["attitude"][key] for r in runs)
        nis = [r["mean_nis"] for r in runs if r.get("mean_nis") is not None]
        extra = (f"  tilt {attitude('roll_pitch_rmse_deg'):.2f} deg, yaw drift {attitude('yaw_drift_deg_per_min'):+.1f} deg/min,"
                 f" orientation {attitude('orientation_rmse_deg'):.2f} deg")
        if nis:
            extra += f", mean NIS {statistics.mean(nis):.3f}"
        print(f"{label:<22} {entry['name']:<15}" + "".join(f" {cell(entry, p):>16}" for _, p in cols) + extra)
print("model and baseline rows: mean±std over seeds; zero-shot on each whole test sequence; ground-truth attitude used (network-only, as AirIO's figures).")
if held_out:
    print("(val) rows: the held-out training flights that selected each seed's epoch and calibrated the 1σ; never trained on.")
print("*_ekf rows: the error-state EKF from the true state at the first sample, no ground truth after it (imu_ekf: the IMU alone in the same filter).")
print("mean NIS: the normalised innovation squared of the velocity updates, mean over the flight; a consistent filter averages 3 (95% band 3 ± 1.96·sqrt(6/N) for N updates: 2.9-3.1 at 20 updates a second over 2 minutes).")
PY
