#!/usr/bin/env bash
# A kanodo ablation grid on a Slurm cluster: one job-array task per shard,
# then a merge job that starts once every shard succeeded (afterok).
#
#   scripts/slurm/ablate.sbatch SHARDS FILE RESULTS [kanodo ablate options...]
#
# Run it on a login node (not through sbatch): it submits itself as the array
# `--array=1-SHARDS`, each task running `kanodo ablate FILE --shard K/SHARDS
# --out RESULTS ...`, and then the merge `kanodo ablate FILE --merge RESULTS`,
# whose table goes to RESULTS/table.txt. It prints the two job ids.
# FILE and RESULTS must be on a filesystem every node sees; FILE is only
# written by the merge. Cells already in RESULTS/cells are not run again, so
# resubmitting after a failure reruns only what is missing.
#
# Cluster specifics come from sbatch's own environment variables, e.g.
#   SBATCH_PARTITION=cpu SBATCH_ACCOUNT=mygroup SBATCH_TIMELIMIT=04:00:00
# and these:
#   KANODO                the kanodo binary (default: kanodo on PATH)
#   KANODO_SHARD_CPUS     CPUs per shard task (default 2)
#   KANODO_SBATCH_ARGS    more sbatch options for both jobs, split on spaces
set -euo pipefail

usage() {
  echo "usage: $0 SHARDS FILE RESULTS [kanodo ablate options...]" >&2
  exit 2
}

[[ $# -ge 3 ]] || usage
shards=$1 file=$2 results=$3
shift 3
[[ $shards =~ ^[1-9][0-9]*$ ]] || { echo "$0: SHARDS must be a positive integer, got '$shards'" >&2; exit 2; }
kanodo=${KANODO:-kanodo}

case "${KANODO_SLURM_STEP:-submit}" in
  submit)
    [[ -z ${SLURM_JOB_ID:-} ]] || { echo "$0: run it directly, it submits itself" >&2; exit 2; }
    [[ -f $file ]] || { echo "$0: $file: no such recording" >&2; exit 1; }
    command -v "$kanodo" >/dev/null || { echo "$0: kanodo binary '$kanodo' not found (set KANODO)" >&2; exit 1; }
    # Absolute paths: the jobs may start in another working directory.
    file=$(realpath "$file")
    mkdir -p "$results/logs"
    results=$(realpath "$results")
    kanodo=$(realpath "$(command -v "$kanodo")")
    read -r -a extra <<<"${KANODO_SBATCH_ARGS:-}"
    common=(--parsable --export=ALL,KANODO="$kanodo" "${extra[@]}")
    array=$(KANODO_SLURM_STEP=shard sbatch "${common[@]}" --job-name=kanodo-ablate \
      --array="1-$shards" --cpus-per-task="${KANODO_SHARD_CPUS:-2}" \
      --output="$results/logs/shard-%a.out" "$0" "$shards" "$file" "$results" "$@")
    array=${array%%;*}
    merge=$(KANODO_SLURM_STEP=merge sbatch "${common[@]}" --job-name=kanodo-ablate-merge \
      --dependency="afterok:$array" --output="$results/table.txt" --error="$results/logs/merge.err" \
      "$0" "$shards" "$file" "$results")
    merge=${merge%%;*}
    echo "array $array"
    echo "merge $merge"
    ;;
  shard)
    shard="${SLURM_ARRAY_TASK_ID:?not in a job array task}/$shards"
    exec "$kanodo" --quiet ablate "$file" --shard "$shard" --out "$results" "$@"
    ;;
  merge)
    exec "$kanodo" --quiet ablate "$file" --merge "$results"
    ;;
  *)
    echo "$0: unknown KANODO_SLURM_STEP '${KANODO_SLURM_STEP}'" >&2
    exit 2
    ;;
esac
