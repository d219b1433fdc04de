#!/usr/bin/env bash
# The whole test suite; .ci/run calls it with CI=true. In order it:
# 1. makes venv-viewer/ once (reused while the pinned versions below stand):
#    rerun-sdk and mcap (tests/viewers.rs), evo (tests/export.rs), rosbags
#    and Pillow (tests/bag.rs, foreign.rs, properties.rs, odometry.rs) and
#    foxglove-sdk (tests/foreign.rs); KANODO_SKIP_RERUN=1 leaves it out;
# 2. installs Foxglove's own decoders with `npm ci` from the committed lock
#    file into tests/foxglove/node_modules, where npm exists
#    (tests/foxglove_decode.rs);
# 3. installs Debian's slurm-wlm and munge where they are missing
#    (tests/slurm.rs starts and stops its own single-node cluster);
#    KANODO_SKIP_SLURM=1 leaves it out, outside CI only;
# 4. checks formatting, clippy and rustdoc with warnings denied, then runs
#    `cargo test --release`.
# A test whose tool or data is missing (these, `unshare` for the full-disk
# test, ../shared/data/euroc for retraining the embedded model) says
# SKIPPED in one line and passes; with CI=true it fails instead.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${KANODO_SKIP_RERUN:-0}" != 1 ]]; then
  # Pinned: the versions the viewer and evo tests were last checked against.
  # A change here reinstalls them into the existing venv.
  # rosbags (with numpy and Pillow, which evo brings too) writes the ROS 1
  # and ROS 2 bags of those tests (scripts/asl_to_bag.py), foxglove-sdk and
  # mcap the Foxglove recordings (scripts/asl_to_foxglove.py).
  viewer_requirements="rerun-sdk==0.46.1 mcap==1.6.0 evo==1.38.1 rosbags==0.11.9 pillow==13.0.0 foxglove-sdk==0.30.3"
  stamp=venv-viewer/.kanodo-requirements
  if [[ ! -x venv-viewer/bin/rerun || ! -x venv-viewer/bin/evo_ape || ! -x venv-viewer/bin/python \
    || "$(cat "$stamp" 2>/dev/null)" != "$viewer_requirements" ]]; then
    python3 -m venv venv-viewer
    # shellcheck disable=SC2086 # one word per requirement
    venv-viewer/bin/pip install --quiet --disable-pip-version-check $viewer_requirements
    echo "$viewer_requirements" >"$stamp"
  fi
  export RERUN_VENV="$PWD/venv-viewer" EVO_VENV="$PWD/venv-viewer" ROSBAGS_VENV="$PWD/venv-viewer"
fi
if command -v npm >/dev/null; then
  lock=tests/foxglove/package-lock.json
  installed=tests/foxglove/node_modules/.package-lock.json
  if [[ ! -f $installed || $lock -nt $installed ]]; then
    npm ci --prefix tests/foxglove --no-audit --no-fund --loglevel=error
  fi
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
# The code, not just the tests: formatting, lints and docs with warnings denied.
cargo fmt --check
cargo clippy --release --all-targets --locked -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --release --no-deps --locked
cargo test --release --locked
