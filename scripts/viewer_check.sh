#!/usr/bin/env bash
# Checks an MCAP file the way Rerun reads it: converts it with the real Rerun
# CLI, fails on any ERROR in the conversion log (`rerun mcap convert` exits 0
# even after errors), and asserts that every channel became the archetype its
# schema should give (per spec/VIEWERS.md).
#
# usage: scripts/viewer_check.sh FILE.mcap
# Needs a virtual environment with the Rerun CLI and the Python `mcap`
# package: RERUN_VENV (default ./venv), made with
#   python3 -m venv venv && venv/bin/pip install rerun-sdk mcap
# Exit status: 0 all good, 1 a mismatch or error, 2 bad usage or no Rerun.
set -euo pipefail

if [[ $# -ne 1 || ! -f "$1" ]]; then
    echo "usage: $0 FILE.mcap" >&2
    exit 2
fi
mcap_file=$1
venv=${RERUN_VENV:-venv}
rerun=$venv/bin/rerun
python=$venv/bin/python
if [[ ! -x $rerun || ! -x $python ]]; then
    echo "viewer_check: no Rerun CLI at $rerun (set RERUN_VENV)" >&2
    exit 2
fi

work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
export RERUN_ANALYTICS=0 # no telemetry prompt or upload from checks

# topic<TAB>schema for every channel, from the file's own summary.
"$python" - "$mcap_file" >"$work/channels.tsv" <<'EOF'
import sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    summary = make_reader(f).get_summary()
if summary is None:
    sys.exit(f"{sys.argv[1]}: no summary section")
for channel in summary.channels.values():
    schema = summary.schemas.get(channel.schema_id)
    print(f"{channel.topic}\t{schema.name if schema else ''}")
EOF

"$rerun" mcap convert "$mcap_file" -o "$work/out.rrd" --application-id viewer_check >"$work/convert.log" 2>&1
"$rerun" rrd print "$work/out.rrd" >"$work/print.txt" 2>&1

status=0
# Colour codes would split "ERROR" from its context; strip them first.
if sed 's/\x1b\[[0-9;]*m//g' "$work/convert.log" | grep -q 'ERROR'; then
    echo "viewer_check: rerun mcap convert logged errors:" >&2
    sed 's/\x1b\[[0-9;]*m//g' "$work/convert.log" | grep 'ERROR' >&2
    status=1
fi

while IFS=$'\t' read -r topic schema; do
    case $schema in
        sensor_msgs/msg/Imu | std_msgs/msg/Float64MultiArray) archetype=Scalars ;;
        foxglove.PoseInFrame | foxglove.PosesInFrame) archetype=InstancePoses3D ;;
        foxglove.FrameTransforms) archetype=Transform3D ;;
        foxglove.CompressedImage) archetype=EncodedImage ;;
        foxglove.CameraCalibration) archetype=Pinhole ;;
        foxglove.PointCloud) archetype=Points3D ;;
        foxglove.Log) archetype=TextLog ;;
        *)
            echo "viewer_check: $topic has schema '$schema', which this check does not know" >&2
            status=1
            continue
            ;;
    esac
    # One line per Rerun chunk: "... - <entity path> - data columns: [A:x B:y]".
    if grep -F -- " - $topic - data columns: [" "$work/print.txt" | grep "[[ ]$archetype:" >/dev/null; then
        echo "ok   $topic ($schema) -> $archetype"
    else
        echo "FAIL $topic ($schema): no $archetype in rerun's output" >&2
        status=1
    fi
done <"$work/channels.tsv"

# Each camera's images must sit on the image plane of its Pinhole (the frame
# Rerun names after the calibration's frame_id), which is what puts them
# inside the camera's frustum in a 3D view.
calibrated=$(awk -F'\t' '$2 == "foxglove.CameraCalibration" { sub("/camera_info$", "", $1); print $1 }' "$work/channels.tsv")
if [[ -n $calibrated ]]; then
    "$rerun" rrd print -vvv "$work/out.rrd" >"$work/verbose.txt" 2>&1
    # The printed chunks of one entity, from its metadata line to the next chunk.
    entity_chunks() { awk -v path="* entity_path: $1" 'index($0, path) { on = 1; next } /^Chunk\(/ { on = 0 } on' "$work/verbose.txt"; }
    for camera in $calibrated; do
        plane=$(entity_chunks "$camera/camera_info" | grep -o '\[[A-Za-z0-9_]*_image_plane\]' | awk 'NR == 1')
        if [[ -z $plane ]]; then
            echo "FAIL $camera/camera_info: no Pinhole image plane in rerun's output" >&2
            status=1
        elif ! grep -q "^$camera/image_raw"$'\t' "$work/channels.tsv"; then
            echo "ok   $camera/camera_info -> Pinhole onto $plane (no images to place)"
        # grep reads to the end (no -q): under pipefail an early exit fails the pipe.
        elif entity_chunks "$camera/image_raw" | grep -F "$plane" >/dev/null; then
            echo "ok   $camera/image_raw on the image plane $plane of its Pinhole"
        else
            echo "FAIL $camera/image_raw: not on its Pinhole's image plane $plane" >&2
            status=1
        fi
    done
fi
exit $status
