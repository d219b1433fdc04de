#!/usr/bin/env python3
"""Open a kanodo MCAP in Rerun on a useful view.

    venv-viewer/bin/python viewers/rerun_view.py demo-out/V1_01_easy.mcap
    venv-viewer/bin/python viewers/rerun_view.py FILE.mcap --save FILE.rbl

The layout: a 3D view with the ground-truth path, each model's and baseline's
chained trajectory (point clouds, which Rerun draws without setup), the
moving frames and both cameras' frusta with their images; time series of dp (true and predicted), chained and overlapping
drift, and the IMU; both camera images. Rerun names the recording after the
file stem, so the blueprint is sent under that application id. With --save the
blueprint is written to an .rbl file instead of spawning a viewer (a blueprint
file applies to recordings of the same application id, i.e. the same stem).
"""

import argparse
from pathlib import Path

import rerun as rr
import rerun.blueprint as rrb


def blueprint() -> rrb.Blueprint:
    trajectories = rrb.Spatial3DView(
        name="trajectories (test split, chained)",
        origin="/",
        contents=[
            "+ /kanodo/**/trajectory_points",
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
            contents=["+ /kanodo/groundtruth/dp", "+ /kanodo/mlp/dp_pred", "+ /kanodo/kan/dp_pred"],
        ),
        rrb.TimeSeriesView(name="drift, chained [m]", contents=["+ /kanodo/**/drift/chained"]),
        rrb.TimeSeriesView(name="drift, overlapping (the study's) [m]", contents=["+ /kanodo/**/drift/overlapping"]),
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
    if args.save:
        blueprint().save(application_id, str(args.save))
        return
    rr.init(application_id, spawn=True)
    rr.send_blueprint(blueprint())
    rr.log_file_from_path(args.mcap)


if __name__ == "__main__":
    main()
