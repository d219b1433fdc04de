// Reads a kanodo MCAP the way Foxglove does and checks every message.
//
//   node tests/foxglove/decode_check.mjs FILE.mcap viewers/foxglove-layout.json
//
// - @mcap/core's indexed reader, chunks decompressed by @mcap/support's
//   handlers (zstd, lz4), every chunk CRC validated;
// - protobuf channels decoded with the type built from the schema's own
//   FileDescriptorSet (@mcap/support's protobufFromBinaryDescriptor, on
//   protobufjs); ROS 2 channels with @foxglove/rosmsg (ros2msg definitions)
//   and @foxglove/rosmsg2-serialization (CDR): the decoders Foxglove runs;
// - every message's fields checked against what its schema promises
//   (finite positions, unit quaternions, PNG bytes, a usable calibration...),
//   and its stamp equal to its log time;
// - every topic and message path the layout uses (plot series such as
//   `/kanodo/kan/dp_pred.data[0]`, 3D topics, image and calibration topics)
//   present, each path resolving to a finite number in every message.
//
// Prints one line per channel; exits 1 on the first problem of each kind
// found (all are listed), 2 on bad usage.

import { open, readFile } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import { parse as parseMessageDefinition } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

const [mcapPath, layoutPath] = process.argv.slice(2);
if (!mcapPath || !layoutPath) {
  console.error("usage: decode_check.mjs FILE.mcap LAYOUT.json");
  process.exit(2);
}

const problems = [];
const fail = (what) => {
  if (problems.length < 50) console.error(`FAIL ${what}`);
  problems.push(what);
};

/// A decoder per channel: `data -> plain object`, as Foxglove's players build them.
function decoderFor(channel, schema) {
  if (channel.messageEncoding === "protobuf" && schema?.encoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    // defaults: proto3 leaves out zero fields; a reader sees them as 0.
    return (data) => type.toObject(type.decode(data), { defaults: true, longs: Number });
  }
  if (channel.messageEncoding === "cdr" && schema?.encoding === "ros2msg") {
    const definitions = parseMessageDefinition(new TextDecoder().decode(schema.data), { ros2: true });
    const reader = new MessageReader(definitions);
    return (data) => reader.readMessage(data);
  }
  throw new Error(`no Foxglove decoder for ${channel.messageEncoding} / ${schema?.encoding}`);
}

const finite = (v) => typeof v === "number" && Number.isFinite(v);
const finiteVector = (v) => v && finite(v.x) && finite(v.y) && finite(v.z);
// Within 1e-4 of unit length: EuRoC records 6 decimals, and its ground-truth
// quaternions are off unit by up to 2.1e-5 (V1_01_easy), kept as recorded.
const unitQuaternion = (q) =>
  q && [q.x, q.y, q.z, q.w].every(finite) && Math.abs(Math.hypot(q.x, q.y, q.z, q.w) - 1) < 1e-4;
// builtin_interfaces/Time {sec, nanosec}; google.protobuf.Timestamp {seconds, nanos}.
const nanos = (t) => BigInt(t.sec ?? t.seconds) * 1_000_000_000n + BigInt(t.nanosec ?? t.nanos);

/// What each schema promises; returns a reason when `m` breaks it.
const checks = {
  "foxglove.PoseInFrame": (m) =>
    !m.frame_id ? "no frame_id" : !finiteVector(m.pose?.position) ? "position not finite"
      : !unitQuaternion(m.pose?.orientation) ? "orientation not a unit quaternion" : null,
  "foxglove.PosesInFrame": (m) =>
    !m.frame_id ? "no frame_id" : m.poses.length === 0 ? "no poses"
      : m.poses.some((p) => !finiteVector(p.position) || !unitQuaternion(p.orientation))
        ? "a pose with a non-finite position or a non-unit quaternion" : null,
  "foxglove.FrameTransforms": (m) =>
    m.transforms.length === 0 ? "no transforms"
      : m.transforms.some((t) => !t.parent_frame_id || !t.child_frame_id || !finiteVector(t.translation)
        || !unitQuaternion(t.rotation)) ? "a transform without frames, finite translation or unit rotation" : null,
  "foxglove.CompressedImage": (m) =>
    m.format !== "png" ? `format ${m.format}` : !m.frame_id ? "no frame_id"
      : !(m.data?.length > 8 && m.data[0] === 0x89 && m.data[1] === 0x50) ? "data is not a PNG" : null,
  "foxglove.CameraCalibration": (m) =>
    !m.frame_id ? "no frame_id" : !(m.width > 0 && m.height > 0) ? "no image size"
      : m.K.length !== 9 || !(m.K[0] > 0) || !m.K.every(finite) ? "K is not a calibrated 3x3 matrix"
      : m.P.length !== 12 || m.R.length !== 9 ? "P or R has the wrong size"
      : m.distortion_model !== "plumb_bob" || m.D.length !== 5 || !m.D.every(finite)
        ? `distortion ${m.distortion_model} with ${m.D.length} coefficients` : null,
  "foxglove.PointCloud": (m) => {
    if (!m.frame_id || m.point_stride <= 0 || m.fields.length === 0) return "no frame, stride or fields";
    if (m.data.length % m.point_stride !== 0) return "data is not a whole number of points";
    const view = new DataView(m.data.buffer, m.data.byteOffset, m.data.byteLength);
    for (let p = 0; p < m.data.length; p += m.point_stride) {
      for (const f of m.fields) {
        // NumericType 7 = FLOAT32, 8 = FLOAT64.
        const v = f.type === 7 ? view.getFloat32(p + f.offset, true) : f.type === 8 ? view.getFloat64(p + f.offset, true) : 0;
        if (!Number.isFinite(v)) return `point field ${f.name} not finite`;
      }
    }
    return null;
  },
  "foxglove.Log": (m) => (!m.message ? "empty log message" : null),
  "sensor_msgs/msg/Imu": (m) =>
    !m.header.frame_id ? "no frame_id" : !finiteVector(m.angular_velocity) || !finiteVector(m.linear_acceleration)
      ? "IMU values not finite"
      : ![m.orientation_covariance, m.angular_velocity_covariance, m.linear_acceleration_covariance]
        .every((c) => c.length === 9 && Array.from(c).every(finite)) ? "a covariance is not 9 finite numbers" : null,
  "std_msgs/msg/Float64MultiArray": (m) =>
    m.data.length === 0 || !Array.from(m.data).every(finite) ? "data empty or not finite"
      : m.layout.dim[0]?.size !== m.data.length ? "layout size differs from the data length" : null,
};

/// `/topic.field[0].other` -> ["/topic", ["field", 0, "other"]].
function parsePath(path) {
  const dot = path.indexOf(".");
  const topic = dot < 0 ? path : path.slice(0, dot);
  const steps = [];
  const rest = dot < 0 ? "" : path.slice(dot);
  const pattern = /\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]/y;
  let match;
  while (pattern.lastIndex < rest.length && (match = pattern.exec(rest))) {
    steps.push(match[1] ?? Number(match[2]));
  }
  if (pattern.lastIndex !== rest.length) throw new Error(`message path ${path}: unsupported syntax`);
  return [topic, steps];
}

// What the layout uses: topics that must have messages, paths that must resolve.
const layout = JSON.parse(await readFile(layoutPath, "utf8"));
const requiredTopics = new Set();
const pathsByTopic = new Map();
for (const [id, panel] of Object.entries(layout.configById)) {
  for (const topic of Object.keys(panel.topics ?? {})) requiredTopics.add(topic);
  for (const key of ["imageTopic", "calibrationTopic"]) {
    if (panel.imageMode?.[key]) requiredTopics.add(panel.imageMode[key]);
  }
  if (panel.topicToRender) requiredTopics.add(panel.topicToRender);
  for (const { value } of panel.paths ?? []) {
    const [topic, steps] = parsePath(value);
    requiredTopics.add(topic);
    if (!pathsByTopic.has(topic)) pathsByTopic.set(topic, []);
    pathsByTopic.get(topic).push({ value, steps, panel: id });
  }
}

const file = await open(mcapPath, "r");
const readable = {
  size: async () => BigInt((await file.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    const { bytesRead } = await file.read(buffer, 0, buffer.length, Number(offset));
    if (bytesRead !== buffer.length) throw new Error(`short read at ${offset}`);
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });

const decoders = new Map();
const counts = new Map();
for (const channel of reader.channelsById.values()) {
  const schema = reader.schemasById.get(channel.schemaId);
  counts.set(channel.id, 0);
  try {
    const check = checks[schema?.name];
    if (!check) throw new Error(`schema ${schema?.name} has no field check here`);
    decoders.set(channel.id, { decode: decoderFor(channel, schema), check, schema: schema.name });
  } catch (error) {
    fail(`${channel.topic}: ${error.message}`);
  }
}

for await (const message of reader.readMessages({ validateCrcs: true })) {
  const channel = reader.channelsById.get(message.channelId);
  const decoder = decoders.get(message.channelId);
  if (!decoder) continue;
  counts.set(message.channelId, counts.get(message.channelId) + 1);
  const where = `${channel.topic} at ${message.logTime} ns`;
  let decoded;
  try {
    decoded = decoder.decode(message.data);
  } catch (error) {
    fail(`${where}: does not decode as ${decoder.schema}: ${error.message}`);
    continue;
  }
  const why = decoder.check(decoded);
  if (why) fail(`${where} (${decoder.schema}): ${why}`);
  const stamp = decoded.timestamp ?? decoded.header?.stamp;
  if (stamp && nanos(stamp) !== message.logTime) fail(`${where}: stamp ${nanos(stamp)} differs from the log time`);
  for (const { value, steps } of pathsByTopic.get(channel.topic) ?? []) {
    const resolved = steps.reduce((v, step) => (v == null ? v : v[step]), decoded);
    if (!finite(resolved)) fail(`${where}: layout path ${value} gives ${resolved}, not a number`);
  }
}
await file.close();

const messagesByTopic = new Map();
for (const channel of reader.channelsById.values()) {
  const n = counts.get(channel.id);
  messagesByTopic.set(channel.topic, (messagesByTopic.get(channel.topic) ?? 0) + n);
  console.log(`ok   ${channel.topic} (${decoders.get(channel.id)?.schema ?? "?"}): ${n} messages decoded`);
  if (n === 0) fail(`${channel.topic}: no messages`);
}
for (const topic of requiredTopics) {
  if (!messagesByTopic.get(topic)) fail(`the layout uses ${topic}, which has no messages in ${mcapPath}`);
}
const pathCount = [...pathsByTopic.values()].reduce((n, paths) => n + paths.length, 0);
console.log(`layout: ${requiredTopics.size} topics, ${pathCount} message paths checked`);
if (problems.length > 0) {
  console.error(`${problems.length} problems`);
  process.exit(1);
}
