// A third-party Foxglove WebSocket client: Foxglove's own FoxgloveClient (@foxglove/ws-protocol)
// over the `ws` package, as tests/tests/foxglove_client.rs runs it.
//
//   node foxglove_client.mjs PREFIX URL SECONDS
//
// PREFIX is where tests/setup/foxglove-client.sh installed the packages. It connects to URL,
// subscribes to every channel advertised (at connect and later), and after SECONDS prints one
// JSON object: serverInfo, per topic {id, schemaName, encoding, schemaEncoding, schemaLength,
// messages, bytes, first (the first payload, hex), firstTimestamp}, the status messages and
// any errors. It exits 1 if it could not connect.
import { createRequire } from "node:module";
import path from "node:path";

const [prefix, url, secondsArg] = process.argv.slice(2);
if (!prefix || !url) {
  console.error("usage: node foxglove_client.mjs PREFIX URL [SECONDS]");
  process.exit(2);
}
const seconds = Number(secondsArg ?? "5");
const require = createRequire(path.join(path.resolve(prefix), "package.json"));
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const WebSocket = require("ws");

const topics = {};
const bySubscription = new Map();
const statuses = [];
const errors = [];
let serverInfo = null;
let opened = false;
let closed = null;

const client = new FoxgloveClient({
  ws: new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]),
});
client.on("open", () => {
  opened = true;
});
client.on("serverInfo", (info) => {
  serverInfo = info;
});
client.on("status", (s) => statuses.push(s));
client.on("error", (e) => errors.push(String((e && e.message) || e)));
client.on("close", (e) => {
  closed = { code: e.code, reason: String(e.reason ?? "") };
});
client.on("advertise", (channels) => {
  for (const ch of channels) {
    topics[ch.topic] = {
      id: ch.id,
      schemaName: ch.schemaName,
      encoding: ch.encoding,
      schemaEncoding: ch.schemaEncoding ?? null,
      schemaLength: ch.schema.length,
      messages: 0,
      bytes: 0,
      first: null,
      firstTimestamp: null,
    };
    bySubscription.set(client.subscribe(ch.id), ch.topic);
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const topic = bySubscription.get(subscriptionId);
  const t = topic === undefined ? undefined : topics[topic];
  if (t === undefined) {
    errors.push(`a message for unknown subscription ${subscriptionId}`);
    return;
  }
  t.messages += 1;
  t.bytes += data.byteLength;
  if (t.first === null) {
    t.first = Buffer.from(data.buffer, data.byteOffset, data.byteLength).toString("hex");
    t.firstTimestamp = timestamp.toString();
  }
});

setTimeout(() => {
  client.close();
  const report = JSON.stringify({ opened, serverInfo, topics, statuses, errors, closed });
  // Exit only once stdout has taken it all: a pipe takes 64 KiB at a time.
  process.stdout.write(report + "\n", () => process.exit(opened ? 0 : 1));
}, seconds * 1000);
