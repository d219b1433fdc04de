#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls this file).
# Installs what the tests need beyond the Rust toolchain: the Rerun CLI from the
# rerun-sdk wheel (and the Python mcap reader), for the viewer-compatibility
# test (tests/viewers.rs). Set KANODO_SKIP_RERUN=1 to
# run without it (that test then says it was skipped). And Slurm, below.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${KANODO_SKIP_RERUN:-0}" != 1 ]]; then
  if [[ ! -x venv-viewer/bin/rerun || ! -x venv-viewer/bin/python ]]; then
    python3 -m venv venv-viewer
    venv-viewer/bin/pip install --quiet --disable-pip-version-check rerun-sdk mcap
  fi
  export RERUN_VENV="$PWD/venv-viewer"
fi
# A real single-node Slurm for tests/slurm.rs: Debian's slurm-wlm and munge.
# The test writes its own configuration into a temporary folder and starts
# and stops the daemons itself. Set KANODO_SKIP_SLURM=1 to run without it
# (outside CI only: with CI=true the test runs and fails if Slurm is missing).
if [[ "${KANODO_SKIP_SLURM:-0}" != 1 || "${CI:-}" == true ]]; then
  if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null \
    || ! command -v sbatch >/dev/null; then
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
  fi
fi
cargo test --release --locked
