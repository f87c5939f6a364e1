// Read a results .mcap with Foxglove's own decoders and print what a Foxglove panel would get, as JSON.
//
// Usage: node tests/js/decode_results.mjs RESULTS.mcap
//
// The file is read with @mcap/core (zstd/lz4 chunks through @mcap/support's decompressors), each channel's ros2msg
// schema parsed by @foxglove/rosmsg and every message of the topics below decoded by
// @foxglove/rosmsg2-serialization's MessageReader (what Foxglove runs on a ROS 2 MCAP). Printed: per topic its
// schema and message count, and per message what the test compares with the frames (stamps as nanosecond
// strings): Image width/height/encoding and its class-id counts, CompressedImage format and JPEG size, PointCloud2
// fields and point count with its class/confidence values, GridMap layers and sizes, OccupancyGrid size and its
// cost values, PatchFeatures' patch count and pixel -> patch map size.
import { readFile } from "node:fs/promises";

import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import { McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";

const POINT_FIELD = { 1: "Int8", 2: "Uint8", 3: "Int16", 4: "Uint16", 5: "Int32", 6: "Uint32", 7: "Float32", 8: "Float64" };

function stampNs(header) {
  return (BigInt(header.stamp.sec) * 1000000000n + BigInt(header.stamp.nanosec)).toString();
}

// width and height of a JPEG from its SOFn marker (what a browser decodes it to)
function jpegSize(bytes) {
  let i = 2;
  while (i + 9 < bytes.length) {
    if (bytes[i] !== 0xff) return null;
    const marker = bytes[i + 1];
    const length = (bytes[i + 2] << 8) | bytes[i + 3];
    if (marker >= 0xc0 && marker <= 0xcf && ![0xc4, 0xc8, 0xcc].includes(marker)) {
      return { height: (bytes[i + 5] << 8) | bytes[i + 6], width: (bytes[i + 7] << 8) | bytes[i + 8] };
    }
    i += 2 + length;
  }
  return null;
}

function histogram(values) {
  const counts = {};
  for (const v of values) counts[v] = (counts[v] ?? 0) + 1;
  return counts;
}

function image(msg) {
  const out = { stamp: stampNs(msg.header), frame_id: msg.header.frame_id, width: msg.width, height: msg.height,
    encoding: msg.encoding, step: msg.step, bytes: msg.data.length };
  if (msg.encoding === "mono8") out.values = histogram(msg.data);
  return out;
}

function compressed(msg) {
  return { stamp: stampNs(msg.header), frame_id: msg.header.frame_id, format: msg.format, bytes: msg.data.length,
    ...(jpegSize(msg.data) ?? {}) };
}

function cloud(msg) {
  const view = new DataView(msg.data.buffer, msg.data.byteOffset, msg.data.byteLength);
  const n = msg.width * msg.height;
  const fields = msg.fields.map((f) => ({ name: f.name, offset: f.offset, datatype: f.datatype, count: f.count }));
  const values = {};
  for (const f of msg.fields) {
    const get = `get${POINT_FIELD[f.datatype]}`;
    const column = [];
    for (let p = 0; p < n; p++) {
      const v = view[get](p * msg.point_step + f.offset, !msg.is_bigendian);
      column.push(Number.isNaN(v) ? null : v);
    }
    values[f.name] = column;
  }
  return { stamp: stampNs(msg.header), frame_id: msg.header.frame_id, points: n, point_step: msg.point_step,
    fields, values };
}

function gridMap(msg) {
  return { stamp: stampNs(msg.header), frame_id: msg.header.frame_id, layers: msg.layers,
    length_x: msg.info.length_x, length_y: msg.info.length_y, resolution: msg.info.resolution,
    sizes: msg.data.map((d) => d.layout.dim.map((dim) => dim.size)),
    values: msg.data.map((d) => d.data.length) };
}

function occupancy(msg) {
  return { stamp: stampNs(msg.header), frame_id: msg.header.frame_id, width: msg.info.width, height: msg.info.height,
    resolution: msg.info.resolution, cells: msg.data.length, values: histogram(msg.data) };
}

function features(msg) {
  return { stamp: stampNs(msg.header), sequence: Number(msg.sequence), n_patches: msg.n_patches,
    patch_ids: { width: msg.patch_ids.width, height: msg.patch_ids.height, encoding: msg.patch_ids.encoding } };
}

function classes(msg) {
  return { stamp: stampNs(msg.header), sequence: Number(msg.sequence), n_patches: msg.n_patches,
    class_names: msg.class_names, abstained: msg.abstained };
}

const SUMMARY = {
  "sensor_msgs/msg/Image": image,
  "sensor_msgs/msg/CompressedImage": compressed,
  "sensor_msgs/msg/PointCloud2": cloud,
  "grid_map_msgs/msg/GridMap": gridMap,
  "nav_msgs/msg/OccupancyGrid": occupancy,
  "terrain_msgs/msg/PatchFeatures": features,
  "terrain_msgs/msg/PatchClasses": classes,
};

async function main(path) {
  const reader = new McapStreamReader({ decompressHandlers: await loadDecompressHandlers(), validateCrcs: true });
  reader.append(await readFile(path));
  const schemas = new Map();
  const channels = new Map();
  const topics = {};
  for (let record; (record = reader.nextRecord()) !== undefined;) {
    if (record.type === "Schema") {
      schemas.set(record.id, record);
    } else if (record.type === "Channel" && !channels.has(record.id)) {  // the summary repeats each channel
      const schema = schemas.get(record.schemaId);
      if (record.messageEncoding !== "cdr" || schema.encoding !== "ros2msg") {
        throw new Error(`${record.topic}: ${record.messageEncoding}/${schema.encoding} is not ROS 2 CDR`);
      }
      const definitions = parse(new TextDecoder().decode(schema.data), { ros2: true });
      channels.set(record.id, { topic: record.topic, schema: schema.name, reader: new MessageReader(definitions) });
      topics[record.topic] = { schema: schema.name, count: 0, messages: [] };
    } else if (record.type === "Message") {
      const channel = channels.get(record.channelId);
      const entry = topics[channel.topic];
      entry.count += 1;
      const summarise = SUMMARY[channel.schema];
      if (summarise !== undefined) {
        entry.messages.push(summarise(channel.reader.readMessage(record.data)));
      }
    }
  }
  if (!reader.done()) throw new Error(`${path}: not a complete MCAP file`);
  process.stdout.write(JSON.stringify({ file: path, topics }) + "\n");
}

if (process.argv.length !== 3) {
  process.stderr.write("usage: node decode_results.mjs RESULTS.mcap\n");
  process.exit(2);
}
main(process.argv[2]).catch((error) => {
  process.stderr.write(`decode_results: ${error.stack ?? error}\n`);
  process.exit(1);
});
