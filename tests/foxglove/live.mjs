// Watch a running stack as Foxglove does over WebSocket: @foxglove/ws-protocol's FoxgloveClient (on the `ws`
// package: Node 20 has no WebSocket of its own) reads the server's info and advertisements and subscribes to every
// channel; each message is decoded by @foxglove/rosmsg (the channel's ros2msg schema) and
// @foxglove/rosmsg2-serialization (its CDR payload), the readers the Foxglove app uses.
//   node live.mjs ws://127.0.0.1:PORT [--reconnect-after N] [--try-forbidden] [--retry SECONDS] [--only TOPIC]
// One JSON line per event on stdout: serverInfo, advertise, subscribed (every channel advertised so far has a
// subscription), message ({connection (1, 2 after a reconnection), topic, log_time (a decimal string), message: a
// digest of the decoded message}), status,
// reconnected; "end" when stdin closes (the client disconnects then). --reconnect-after N: after N joint states,
// disconnect, connect again and subscribe to everything again. --try-forbidden: once subscribed, try what a
// read-only server refuses (advertise a channel and publish on it, get and set parameters, call a service).
// Exits 1 on a schema or message that does not decode.
import wsProtocol from "@foxglove/ws-protocol"; // CommonJS: no named exports
import { parse } from "@foxglove/rosmsg";
import { MessageReader, MessageWriter } from "@foxglove/rosmsg2-serialization";
import { readFileSync } from "node:fs";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const url = process.argv[2];
const reconnectAfter = process.argv.includes("--reconnect-after")
  ? Number(process.argv[process.argv.indexOf("--reconnect-after") + 1])
  : 0;
const tryForbidden = process.argv.includes("--try-forbidden");
// --publish TOPIC TYPE SCHEMA_FILE MESSAGE_JSON: once the server has said who it is, advertise TOPIC and publish
// MESSAGE_JSON on it every 0.1 s (as a joystick would), written as CDR by @foxglove/rosmsg2-serialization from the
// ros2msg schema in SCHEMA_FILE.
const publish = process.argv.includes("--publish") ? process.argv.slice(process.argv.indexOf("--publish") + 1) : null;
// --only TOPIC: subscribe to that channel alone (the others are advertised, not watched).
const only = process.argv.includes("--only") ? process.argv[process.argv.indexOf("--only") + 1] : null;
// --retry SECONDS: a server that is not listening yet is tried again every 0.2 s for that long.
const retryUntil = process.argv.includes("--retry")
  ? Date.now() + 1000 * Number(process.argv[process.argv.indexOf("--retry") + 1])
  : 0;

function emit(event) {
  process.stdout.write(JSON.stringify(event, (_, v) => (typeof v === "bigint" ? v.toString() : v)) + "\n");
}

function digest(topic, schemaName, message) {
  if (schemaName.endsWith("JointState")) {
    const stamp = message.header.stamp;
    return { stamp: [stamp.sec, stamp.nanosec], name: message.name, position: Array.from(message.position),
             velocity: Array.from(message.velocity) };
  }
  if (schemaName.endsWith("MarkerArray")) {
    const first = message.markers[0];
    return { markers: message.markers.length, first: first ? { ns: first.ns, type: first.type,
             position: first.pose.position, points: first.points.length } : null };
  }
  if (schemaName.endsWith("DiagnosticArray")) {
    return { status: message.status.map((s) => ({ name: s.name, level: s.level, message: s.message,
             values: Object.fromEntries(s.values.map((kv) => [kv.key, kv.value])) })) };
  }
  if (schemaName.endsWith("EpisodeStep")) {
    return { episode: message.episode, step: message.step, reward: message.reward };
  }
  return { fields: Object.keys(message) };
}

let jointStates = 0;
let connections = 0;
let ended = false;
let client;

function connect(reconnected) {
  const channels = new Map(); // id -> {topic, schemaName, reader}
  let forbiddenTried = false;
  let opened = false;
  let closed = false; // what arrives after close() belongs to a connection this client has left
  const connection = ++connections;
  client = new FoxgloveClient({ ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]) });
  client.on("open", () => { opened = true; });
  client.on("error", (error) => {
    if (!opened && Date.now() < retryUntil && !ended) {
      setTimeout(() => connect(reconnected), 200);
      return;
    }
    emit({ event: "error", message: String(error?.message ?? error) });
  });
  client.on("serverInfo", (info) => {
    emit({ event: "serverInfo", info });
    if (publish && !reconnected) {
      const [topic, schemaName, schemaFile, json] = publish;
      const writer = new MessageWriter(parse(readFileSync(schemaFile, "utf8"), { ros2: true }));
      const channel = client.advertise({ topic, encoding: "cdr", schemaName });
      const data = writer.writeMessage(JSON.parse(json));
      setInterval(() => { if (!ended) client.sendMessage(channel, data); }, 100);
      emit({ event: "publishing", topic });
    }
  });
  client.on("status", (status) => emit({ event: "status", level: status.level, message: status.message }));
  client.on("advertise", (advertised) => {
    for (const channel of advertised) {
      if (only !== null && channel.topic !== only) continue;
      let reader;
      try {
        if (channel.encoding !== "cdr" || channel.schemaEncoding !== "ros2msg") {
          throw new Error(`encoding ${channel.encoding}, schema encoding ${channel.schemaEncoding}`);
        }
        reader = new MessageReader(parse(channel.schema, { ros2: true }));
      } catch (error) {
        console.error(`channel ${channel.topic} (${channel.schemaName}) does not parse: ${error.message}`);
        process.exit(1);
      }
      const subscription = client.subscribe(channel.id);
      channels.set(subscription, { topic: channel.topic, schemaName: channel.schemaName, reader });
    }
    emit({ event: "advertise", topics: advertised.map((c) => c.topic), schemas: advertised.map((c) => c.schemaName) });
    emit({ event: "subscribed", channels: channels.size, reconnected });
    if (tryForbidden && !forbiddenTried) {
      forbiddenTried = true;
      const mine = client.advertise({ topic: "/sim/action", encoding: "cdr", schemaName: "implant_msgs/msg/ActionCommand" });
      client.sendMessage(mine, new Uint8Array([0, 1, 0, 0]));
      client.getParameters(["/implant_planner.budget"], "get");
      client.setParameters([{ name: "/implant_planner.budget", value: 1 }], "set");
      client.sendServiceCallRequest({ serviceId: 1, callId: 1, encoding: "cdr", data: new DataView(new ArrayBuffer(4)) });
      emit({ event: "forbidden_sent", requests: 5 });
    }
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const channel = channels.get(subscriptionId);
    if (channel === undefined || closed) return;
    let message;
    try {
      message = channel.reader.readMessage(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    } catch (error) {
      console.error(`a message of ${channel.topic} does not decode: ${error.message}`);
      process.exit(1);
    }
    emit({ event: "message", connection, topic: channel.topic, log_time: timestamp,
           message: digest(channel.topic, channel.schemaName, message) });
    if (channel.schemaName.endsWith("JointState")) {
      jointStates += 1;
      if (reconnectAfter && jointStates === reconnectAfter && !reconnected) {
        closed = true;
        client.close();
        emit({ event: "disconnected", joint_states: jointStates });
        setTimeout(() => { if (!ended) connect(true); }, 300);
      }
    }
  });
}

connect(false);
process.stdin.resume();
process.stdin.on("end", () => {
  ended = true;
  emit({ event: "end", joint_states: jointStates });
  client.close();
  setTimeout(() => process.exit(0), 100);
});
