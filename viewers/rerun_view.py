#!/usr/bin/env python3
"""Open a kanodo MCAP in Rerun on a useful view.

    venv-viewer/bin/python viewers/rerun_view.py demo-out/V1_01_easy.mcap
    venv-viewer/bin/python viewers/rerun_view.py FILE.mcap --save FILE.rbl

The layout: a 3D view with the ground-truth path, each model's and baseline's
chained trajectory (point clouds, which Rerun draws without setup), the
moving frames and both cameras' frusta with their images, and the odometry's
path (kanodo odometry, also on a recording without ground truth); time series
of dp (true and predicted), chained and overlapping drift, the odometry's body
velocity (network and filter) and attitude, and the IMU; both camera images. Rerun names the recording after the
file stem, so the blueprint is sent under that application id. With --save the
blueprint is written to an .rbl file instead of spawning a viewer (a blueprint
file applies to recordings of the same application id, i.e. the same stem).

Rerun's entity filters match a path or a whole subtree (`/**` at the end)
only, so the views list kanodo's result topics one by one: the file's topics
that match the patterns below. The patterns follow kanodo's results layout
(src/results/layout.rs); tests/viewers.rs checks that each one matches topics
of that layout, so a renamed topic fails the test instead of emptying a view.
"""

import argparse
import re
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb
from mcap.reader import make_reader

# `*` stands for one path segment, `**` for any number of them.
TRAJECTORY_POINTS = "/kanodo/**/trajectory_points"
TRUE_DP = "/kanodo/groundtruth/dp"
MODEL_DP = "/kanodo/*/dp_pred"
DRIFT_CHAINED = "/kanodo/**/drift/chained"
DRIFT_OVERLAPPING = "/kanodo/**/drift/overlapping"
ODOMETRY_VELOCITY = "/kanodo/odometry/*velocity"
ODOMETRY_ATTITUDE = "/kanodo/odometry/roll_pitch_yaw"


def pattern_regex(pattern: str) -> "re.Pattern[str]":
    pieces = re.split(r"(\*\*|\*)", pattern)
    return re.compile("".join(".*" if p == "**" else "[^/]*" if p == "*" else re.escape(p) for p in pieces) + "$")


def file_topics(mcap: Path) -> list[str]:
    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    return sorted(c.topic for c in summary.channels.values()) if summary else []


def matching(topics: list[str], *patterns: str) -> list[str]:
    regexes = [pattern_regex(p) for p in patterns]
    return [f"+ {t}" for t in topics if any(r.match(t) for r in regexes)]


def blueprint(topics: list[str]) -> rrb.Blueprint:
    trajectories = rrb.Spatial3DView(
        name="trajectories (test split, chained)",
        origin="/",
        contents=[
            *matching(topics, TRAJECTORY_POINTS),
            "+ /groundtruth/pose",
            "+ /tf/**",
            "+ /tf_static/**",
            # Each camera's Pinhole (from /camN/camera_info) and its images,
            # which Rerun places on that pinhole's image plane: the frames
            # appear inside their frusta, where the frame tree puts them.
            "+ /cam0/**",
            "+ /cam1/**",
        ],
    )
    plots = rrb.Vertical(
        rrb.TimeSeriesView(
            name="dp: true vs predicted [m]",
            contents=matching(topics, TRUE_DP, MODEL_DP),
        ),
        rrb.TimeSeriesView(name="drift, chained [m]", contents=matching(topics, DRIFT_CHAINED)),
        rrb.TimeSeriesView(
            name="drift, overlapping (the study's) [m]", contents=matching(topics, DRIFT_OVERLAPPING)
        ),
        rrb.TimeSeriesView(
            name="odometry: body velocity, network vs filter [m/s]", contents=matching(topics, ODOMETRY_VELOCITY)
        ),
        rrb.TimeSeriesView(name="odometry: roll, pitch, yaw [deg]", contents=matching(topics, ODOMETRY_ATTITUDE)),
        rrb.TimeSeriesView(name="IMU", contents=["+ /imu0/**"]),
    )
    cameras = rrb.Horizontal(
        rrb.Spatial2DView(name="cam0", origin="/cam0/image_raw"),
        rrb.Spatial2DView(name="cam1", origin="/cam1/image_raw"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(trajectories, cameras, row_shares=[3, 1]), plots, column_shares=[3, 2]),
        collapse_panels=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mcap", type=Path)
    parser.add_argument("--save", type=Path, help="write the blueprint to this .rbl file and exit")
    args = parser.parse_args()
    application_id = args.mcap.stem
    view = blueprint(file_topics(args.mcap))
    if args.save:
        view.save(application_id, str(args.save))
        return
    rr.init(application_id, spawn=True)
    rr.send_blueprint(view)
    rr.log_file_from_path(args.mcap)


if __name__ == "__main__":
    main()
