#!/usr/bin/env bash
# The whole test suite, as CI runs it (.ci/run calls this file).
# Installs what the tests need beyond the Rust toolchain, into venv-viewer/
# (made once, reused): the Rerun CLI from the rerun-sdk wheel and the Python
# mcap reader, for the viewer-compatibility test (tests/viewers.rs), and evo,
# for the trajectory-metric agreement test (tests/export.rs). Set
# KANODO_SKIP_RERUN=1 to run without them (those tests then say they were
# skipped; under CI=true the evo test fails instead). Also installs, with
# `npm ci` from the committed lock file, the Node packages of Foxglove's own
# decoders into tests/foxglove/node_modules (once per lock file), for
# tests/foxglove_decode.rs; without node that test fails under CI=true.
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${KANODO_SKIP_RERUN:-0}" != 1 ]]; then
  if [[ ! -x venv-viewer/bin/rerun || ! -x venv-viewer/bin/evo_ape || ! -x venv-viewer/bin/python ]]; then
    python3 -m venv venv-viewer
    venv-viewer/bin/pip install --quiet --disable-pip-version-check rerun-sdk mcap evo
  fi
  export RERUN_VENV="$PWD/venv-viewer" EVO_VENV="$PWD/venv-viewer"
fi
if command -v npm >/dev/null; then
  lock=tests/foxglove/package-lock.json
  installed=tests/foxglove/node_modules/.package-lock.json
  if [[ ! -f $installed || $lock -nt $installed ]]; then
    npm ci --prefix tests/foxglove --no-audit --no-fund --loglevel=error
  fi
fi
cargo test --release --locked
