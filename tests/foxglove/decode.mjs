// Decode every message of an MCAP file with Foxglove's own readers, as the Foxglove app does for a ROS 2 bag:
// @mcap/core reads the records (CRCs checked, chunks decompressed by @mcap/support), @foxglove/rosmsg parses
// each ros2msg schema, @foxglove/rosmsg2-serialization decodes the CDR.
//   node decode.mjs FILE.mcap   -> one JSON line per message {topic, schema, log_time (a decimal string: ns exceed 2^53), message}
// Exits 1, naming the schema or channel, on the first definition or message that does not parse.
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { loadDecompressHandlers } from "@mcap/support";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";

function plain(value) {
  if (typeof value === "bigint") return Number(value);
  if (ArrayBuffer.isView(value)) return Array.from(value, plain);
  if (Array.isArray(value)) return value.map(plain);
  if (value !== null && typeof value === "object") {
    return Object.fromEntries(Object.entries(value).map(([k, v]) => [k, plain(v)]));
  }
  return value;
}

const reader = new McapStreamReader({ decompressHandlers: await loadDecompressHandlers(), validateCrcs: true });
reader.append(readFileSync(process.argv[2]));
const schemas = new Map();
const channels = new Map();
const out = [];
for (let record; (record = reader.nextRecord()); ) {
  if (record.type === "Schema") {
    if (record.encoding !== "ros2msg") throw new Error(`schema ${record.name}: encoding ${record.encoding}`);
    const text = new TextDecoder().decode(record.data);
    try {
      schemas.set(record.id, { name: record.name, reader: new MessageReader(parse(text, { ros2: true })) });
    } catch (error) {
      console.error(`schema ${record.name} does not parse: ${error.message}`);
      process.exit(1);
    }
  } else if (record.type === "Channel") {
    channels.set(record.id, record);
  } else if (record.type === "Message") {
    const channel = channels.get(record.channelId);
    const schema = schemas.get(channel.schemaId);
    let message;
    try {
      message = schema.reader.readMessage(record.data);
    } catch (error) {
      console.error(`message on ${channel.topic} (${schema.name}) does not decode: ${error.message}`);
      process.exit(1);
    }
    out.push(JSON.stringify({ topic: channel.topic, schema: schema.name, log_time: record.logTime.toString(),
                              message: plain(message) }));
  }
}
if (!reader.done()) {
  console.error("the file ends inside a record");
  process.exit(1);
}
process.stdout.write(out.join("\n") + (out.length ? "\n" : ""));
