#!/usr/bin/env python3
"""Writes an EuRoC ASL folder as a ROS 1 bag with the `rosbags` library, with
EuRoC's topic names and message types, as the dataset's own bags have them:

  /imu0                           sensor_msgs/Imu             (mav0/imu0)
  /cam0/image_raw, /cam1/image_raw sensor_msgs/Image, mono8  (mav0/camN, PNGs)
  /vicon/firefly_sbx/firefly_sbx  geometry_msgs/TransformStamped (mav0/vicon0)
  /leica/position                 geometry_msgs/PointStamped  (mav0/leica0)

With --rosbag2, a ROS 2 bag in MCAP storage instead (OUT is then its
folder, holding metadata.yaml and one .mcap file), as `ros2 bag record`
would hold a robot's own recording: /imu (sensor_msgs/msg/Imu) and
/mocap/pose (geometry_msgs/msg/PoseStamped, from state_groundtruth_estimate0
or a --tum file), CDR. --imu-turned writes the IMU in a frame `imu` turned
180 degrees about z from the body's (exactly: x and y change sign), with
/tf_static (tf2_msgs/msg/TFMessage) saying so; --zero-quaternions writes the
poses with an all-zero orientation, --truth-points the positions alone as
geometry_msgs/msg/PointStamped on /mocap/position.

Each message's header stamp and log time are the row's nanosecond stamp.
Test data made by the ecosystem's writer, not by kanodo (tests/bag.rs,
tests/foreign.rs):

  python3 scripts/asl_to_bag.py ASL_DIR out.bag [--seconds 2] [--imu-backwards 5] [--drop /imu0]
  python3 scripts/asl_to_bag.py ASL_DIR out_dir --rosbag2 [--tum gt.tum] [--also-imu /imu_raw] [--imu-every 2]
      [--imu-turned] [--zero-quaternions] [--truth-points]

Needs rosbags, numpy and Pillow (scripts/test.sh installs them into venv-viewer/).
"""

import argparse
import csv
from pathlib import Path

import numpy as np
from PIL import Image
from rosbags import rosbag1, rosbag2
from rosbags.typesys import Stores, get_typestore

# The ROS 1 types, or the ROS 2 ones with --rosbag2 (set in main).
STORE = get_typestore(Stores.ROS1_NOETIC)
T = STORE.types
ROS2 = False


def rows(path):
    """The data rows of a EuRoC CSV (the `#` header skipped)."""
    with open(path, newline="") as f:
        for row in csv.reader(f):
            if row and not row[0].startswith("#"):
                yield [field.strip() for field in row]


def tum_rows(path):
    """A TUM file's rows as EuRoC's (ns, px, py, pz, qw, qx, qy, qz), the stamp exact."""
    for line in open(path):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        seconds, _, fraction = fields[0].partition(".")
        t = int(seconds) * 1_000_000_000 + int((fraction + "000000000")[:9])
        tx, ty, tz, qx, qy, qz, qw = fields[1:8]
        yield [str(t), tx, ty, tz, qw, qx, qy, qz]


def header(t_ns, frame_id):
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)
    # ROS 2 dropped the sequence number.
    extra = {} if ROS2 else {"seq": 0}
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id, **extra)


def vector(x, y, z):
    return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


# With --imu-turned: the IMU's x and y axes point the other way from the body's.
IMU_TURNED = False


def imu(row):
    t, gx, gy, gz, ax, ay, az = int(row[0]), *map(float, row[1:7])
    if IMU_TURNED:
        gx, gy, ax, ay = -gx, -gy, -ax, -ay
    zeros = np.zeros(9, dtype=np.float64)
    return t, T["sensor_msgs/msg/Imu"](
        header=header(t, "imu" if IMU_TURNED else "imu4"),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
        orientation_covariance=np.array([-1.0] + [0.0] * 8),
        angular_velocity=vector(gx, gy, gz),
        angular_velocity_covariance=zeros,
        linear_acceleration=vector(ax, ay, az),
        linear_acceleration_covariance=zeros,
    )


def vicon(row):
    t = int(row[0])
    px, py, pz, qw, qx, qy, qz = map(float, row[1:8])
    transform = T["geometry_msgs/msg/Transform"](
        translation=vector(px, py, pz), rotation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)
    )
    return t, T["geometry_msgs/msg/TransformStamped"](
        header=header(t, "/vicon/world"), child_frame_id="/vicon/firefly_sbx/firefly_sbx", transform=transform
    )


# With --zero-quaternions: every pose's orientation is (0, 0, 0, 0).
ZERO_QUATERNIONS = False


def pose(row):
    t = int(row[0])
    px, py, pz, qw, qx, qy, qz = map(float, row[1:8])
    if ZERO_QUATERNIONS:
        qw = qx = qy = qz = 0.0
    value = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
        orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
    )
    return t, T["geometry_msgs/msg/PoseStamped"](header=header(t, "world"), pose=value)


def turned_imu(t):
    """/tf_static: the IMU frame `imu` turned 180 degrees about z in `body`."""
    turn = T["geometry_msgs/msg/Transform"](
        translation=vector(0.0, 0.0, 0.0), rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=1.0, w=0.0)
    )
    transform = T["geometry_msgs/msg/TransformStamped"](header=header(t, "body"), child_frame_id="imu", transform=turn)
    return t, T["tf2_msgs/msg/TFMessage"](transforms=[transform])


def leica(row):
    t = int(row[0])
    x, y, z = map(float, row[1:4])
    point = T["geometry_msgs/msg/Point"](x=x, y=y, z=z)
    return t, T["geometry_msgs/msg/PointStamped"](header=header(t, "leica"), point=point)


def image(folder):
    def message(row):
        t = int(row[0])
        pixels = np.asarray(Image.open(folder / "data" / row[1]).convert("L"), dtype=np.uint8)
        height, width = pixels.shape
        return t, T["sensor_msgs/msg/Image"](
            header=header(t, folder.name),
            height=height,
            width=width,
            encoding="mono8",
            is_bigendian=0,
            step=width,
            data=pixels.reshape(-1),
        )

    return message


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("asl", type=Path, help="a folder holding mav0/")
    parser.add_argument("bag", type=Path, help="the bag (with --rosbag2, its folder, which must not exist)")
    parser.add_argument("--rosbag2", action="store_true", help="a ROS 2 bag in MCAP storage: /imu, /mocap/pose")
    parser.add_argument("--tum", type=Path, help="with --rosbag2: the ground truth as a TUM file")
    parser.add_argument("--also-imu", metavar="TOPIC", help="with --rosbag2: the IMU on TOPIC as well")
    parser.add_argument("--seconds", type=float, help="only the first SECONDS after the first IMU sample")
    parser.add_argument("--imu-every", type=int, default=1, metavar="N", help="only every N-th IMU sample (200/N Hz)")
    parser.add_argument("--imu-backwards", type=int, metavar="N", help="swap the stamps of IMU messages N and N+1")
    parser.add_argument("--drop", action="append", default=[], metavar="TOPIC", help="leave TOPIC out")
    parser.add_argument("--imu-turned", action="store_true", help="with --rosbag2: the IMU turned about z, /tf_static")
    parser.add_argument("--zero-quaternions", action="store_true", help="with --rosbag2: poses without orientation")
    parser.add_argument("--truth-points", action="store_true", help="with --rosbag2: positions only, PointStamped")
    args = parser.parse_args()
    global IMU_TURNED, ZERO_QUATERNIONS
    IMU_TURNED, ZERO_QUATERNIONS = args.imu_turned, args.zero_quaternions
    mav0 = args.asl / "mav0"
    csv_rows = lambda folder: rows(folder / "data.csv") if (folder / "data.csv").is_file() else []
    imu_topic = "/imu" if args.rosbag2 else "/imu0"
    if args.rosbag2:
        global STORE, T, ROS2
        STORE, ROS2 = get_typestore(Stores.ROS2_HUMBLE), True
        T = STORE.types
        truth = tum_rows(args.tum) if args.tum else csv_rows(mav0 / "state_groundtruth_estimate0")
        streams = [(imu_topic, "sensor_msgs/msg/Imu", list(csv_rows(mav0 / "imu0"))[:: args.imu_every], imu)]
        if args.also_imu:
            streams.append((args.also_imu, "sensor_msgs/msg/Imu", csv_rows(mav0 / "imu0"), imu))
        if args.truth_points:
            streams.append(("/mocap/position", "geometry_msgs/msg/PointStamped", truth, leica))
        else:
            streams.append(("/mocap/pose", "geometry_msgs/msg/PoseStamped", truth, pose))
    else:
        streams = [
            (imu_topic, "sensor_msgs/msg/Imu", csv_rows(mav0 / "imu0"), imu),
            ("/cam0/image_raw", "sensor_msgs/msg/Image", csv_rows(mav0 / "cam0"), image(mav0 / "cam0")),
            ("/cam1/image_raw", "sensor_msgs/msg/Image", csv_rows(mav0 / "cam1"), image(mav0 / "cam1")),
            ("/vicon/firefly_sbx/firefly_sbx", "geometry_msgs/msg/TransformStamped", csv_rows(mav0 / "vicon0"), vicon),
            ("/leica/position", "geometry_msgs/msg/PointStamped", csv_rows(mav0 / "leica0"), leica),
        ]
    messages = []
    for order, (topic, msgtype, stream_rows, convert) in enumerate(streams):
        for index, row in enumerate(stream_rows):
            messages.append((int(row[0]), order, index, topic, msgtype, convert, row))
    first = min(m[0] for m in messages if m[1] == 0)
    if args.seconds is not None:
        end = first + round(args.seconds * 1e9)
        messages = [m for m in messages if m[0] < end]
    messages = [m for m in messages if m[3] not in args.drop]
    messages.sort(key=lambda m: m[:3])
    if args.imu_turned:
        # Latched before everything else, as robot_state_publisher does.
        messages.insert(0, (first, -1, 0, "/tf_static", "tf2_msgs/msg/TFMessage", lambda row: turned_imu(int(row[0])), [str(first)]))
    imu_rows = [m[6] for m in messages if m[3] == imu_topic]
    if args.rosbag2:
        writer, serialize = rosbag2.Writer(args.bag, version=9, storage_plugin=rosbag2.StoragePlugin.MCAP), STORE.serialize_cdr
    else:
        args.bag.unlink(missing_ok=True)
        writer, serialize = rosbag1.Writer(args.bag), STORE.serialize_ros1
    with writer:
        connections = {}
        imu_index = 0
        for t, _, _, topic, msgtype, convert, row in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=STORE)
            stamp, message = convert(row)
            if topic == imu_topic and args.imu_backwards is not None:
                # Message N gets N+1's stamp and N+1 gets N's: N+1 goes backwards.
                swap = {args.imu_backwards: args.imu_backwards + 1, args.imu_backwards + 1: args.imu_backwards}
                if imu_index in swap:
                    stamp, message = convert([imu_rows[swap[imu_index]][0], *row[1:]])
                imu_index += 1
            writer.write(connections[topic], stamp, serialize(message, msgtype))


if __name__ == "__main__":
    main()
