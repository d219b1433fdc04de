"""Writes fixtures/lz4/series.mcap: an MCAP whose one chunk is lz4, written by
another tool than kanodo (the `mcap` Python package, whose lz4 chunks are
liblz4 frames: `lz4.frame.compress`, linked 64 KiB blocks, content size
stored), for the reader test `lz4_chunks_of_another_writer_are_read`.

1200 messages on `/series` (std_msgs/msg/Float64MultiArray, CDR), message i
at log time 5 + i holding [i, -2.0]: about 75 KB of chunk records, so the
frame has two blocks and the second refers back into the first.

Run with the venv scripts/test.sh makes: venv-viewer/bin/python scripts/lz4_fixture.py
"""

import struct
from pathlib import Path

from mcap.writer import CompressionType, Writer

OUT = Path(__file__).resolve().parent.parent / "fixtures" / "lz4" / "series.mcap"


def float64_array(values):
    # CDR little-endian: encapsulation header, an empty layout (no dims,
    # data_offset 0), the data's length, padding to 8 bytes, the doubles.
    body = struct.pack("<III", 0, 0, len(values)) + b"\0" * 4 + struct.pack(f"<{len(values)}d", *values)
    return b"\x00\x01\x00\x00" + body


def main():
    with open(OUT, "wb") as f:
        writer = Writer(f, compression=CompressionType.LZ4)
        writer.start(profile="", library="scripts/lz4_fixture.py")
        schema = writer.register_schema("std_msgs/msg/Float64MultiArray", "ros2msg", b"float64[] data")
        channel = writer.register_channel("/series", "cdr", schema)
        for i in range(1200):
            writer.add_message(channel, log_time=5 + i, publish_time=5 + i, data=float64_array([float(i), -2.0]), sequence=i)
        writer.finish()


if __name__ == "__main__":
    main()
