#!/usr/bin/env python3
"""Checks that two kanodo binaries write the same outputs, timings masked.

    venv-viewer/bin/python scripts/same_outputs.py OLD_KANODO NEW_KANODO

A refactor that should change nothing a user sees is run through this before
it lands: the demo (convert, evaluate mlp and kan, the summary), an
ablation, a report, and a fused evaluation (train a body-velocity KAN, then
`evaluate --fuse ekf`) run with each binary in a folder of its own, on the
bundled V1_01_easy. Every file they write and everything they print is then
compared:

- JSON (files, MCAP messages, attachments and metadata): the same keys in
  the same order and the same values, after every field whose name holds
  "seconds" is set to null (training and evaluation times);
- MCAP files: every message (topic, log and publish time, bytes), every
  attachment and every metadata record;
- everything else (figures, report.md, TUM and CSV files, printed tables):
  byte for byte, after numbers followed by " s" (times) are masked.

Needs the `mcap` package (scripts/test.sh installs it into venv-viewer/).
Exits 1 and names each difference when any is found.
"""

import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

TIME = re.compile(rb"\d+(\.\d+)?( ?s\b| ?ms\b)")


def run(binary, folder):
    """The commands, in order; returns what each printed."""
    demo = folder / "demo"
    mcap = demo / "V1_01_easy.mcap"
    model = folder / "kan-velocity.json"
    velocity = ["--features", "body-history", "--target", "body-velocity"]
    commands = [
        ["demo", "--out", str(demo)],
        ["ablate", str(mcap), "--rates", "100,200", "--windows", "10,20", "--max-epochs", "3",
         "--out", str(folder / "ablation")],
        ["report", str(mcap), "--out", str(folder / "report")],
        ["train", str(mcap), "--model", "kan", *velocity, "--max-epochs", "5", "--model-out", str(model)],
        ["evaluate", str(mcap), "--model", "kan", *velocity, "--weights", str(model), "--fuse", "ekf",
         "--replace", "--mcap-out", str(folder / "fused.mcap")],
    ]
    printed = []
    for command in commands:
        done = subprocess.run([binary, "--quiet", *command], capture_output=True, check=False)
        if done.returncode != 0:
            sys.exit(f"{binary} {' '.join(command)} failed:\n{done.stderr.decode()}")
        printed.append((" ".join(command[:1]), done.stdout))
    return printed


def object_without_timings(pairs):
    """A JSON object as its (key, value) pairs in order, timings nulled: key
    order counts, as it does in the bytes."""
    return ("object", [(k, None if "seconds" in k else v) for k, v in pairs])


def json_masked(data):
    """JSON without its timings where `data` is JSON, else `data` itself."""
    try:
        return json.loads(data, object_pairs_hook=object_without_timings)
    except (ValueError, UnicodeDecodeError):
        return data


def masked(data):
    """JSON without its timings, else bytes with the times in them masked."""
    value = json_masked(data)
    return TIME.sub(b"<time>", value) if value is data else value


def protobuf_fields(data):
    """A protobuf message's top-level fields, length-delimited ones with the
    times in them masked (a `foxglove.Log` line holds training times)."""

    def varint(at):
        value, shift = 0, 0
        while True:
            byte = data[at]
            value |= (byte & 0x7F) << shift
            at, shift = at + 1, shift + 7
            if byte < 0x80:
                return value, at

    fields, at = [], 0
    while at < len(data):
        key, at = varint(at)
        wire = key & 7
        if wire == 0:
            value, at = varint(at)
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value, at = data[at:at + size], at + size
        elif wire == 2:
            size, at = varint(at)
            value, at = TIME.sub(b"<time>", data[at:at + size]), at + size
        else:
            return data
        fields.append((key >> 3, value))
    return fields


def message_contents(encoding, data):
    return protobuf_fields(data) if encoding == "protobuf" else json_masked(data)


def mcap_contents(path):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        messages = [
            (channel.topic, message.log_time, message.publish_time, message_contents(channel.message_encoding, message.data))
            for _, channel, message in reader.iter_messages(log_time_order=False)
        ]
        attachments = {a.name: masked(a.data) for a in reader.iter_attachments()}
        metadata = {m.name: [(k, json_masked(v)) for k, v in m.metadata.items()] for m in reader.iter_metadata()}
    return messages, attachments, metadata


def contents(path):
    if path.suffix == ".mcap":
        return mcap_contents(path)
    return masked(path.read_bytes())


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    old, new = (str(Path(b).resolve()) for b in sys.argv[1:])
    with tempfile.TemporaryDirectory() as tmp:
        # Both run in the same folder (moved aside after), so the paths
        # they print and store are the same.
        folder, folders, printed = Path(tmp) / "run", [Path(tmp) / "old", Path(tmp) / "new"], []
        for binary, kept in zip((old, new), folders):
            printed.append(run(binary, folder))
            folder.rename(kept)
        differences = [
            f"what `{a[0]}` printed" for a, b in zip(*printed) if masked(a[1]) != masked(b[1])
        ]
        files = [sorted(p.relative_to(f) for p in f.rglob("*") if p.is_file()) for f in folders]
        if files[0] != files[1]:
            differences.append(f"the files written: {sorted(set(files[0]) ^ set(files[1]))}")
        for name in files[0]:
            if name in files[1] and contents(folders[0] / name) != contents(folders[1] / name):
                differences.append(str(name))
        compared = len(files[0]) + len(printed[0])
    for difference in differences:
        print(f"differs: {difference}")
    if differences:
        sys.exit(1)
    print(f"same: {compared} outputs of 5 commands (files and printed text), timings masked")


if __name__ == "__main__":
    main()
