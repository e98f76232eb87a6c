// @foxglove/ws-protocol's FoxgloveClient on a live heli-telemetry foxglove server:
// subscribes to every channel advertised, prints "connected" on the server's info, then
// keeps every message until a status says SAFE or FAULT (or the timeout), and writes
// what it got as JSON to OUT (a file: a pipe would cut the exit's last write short).
//   node ws_client.mjs ws://127.0.0.1:PORT TIMEOUT_S OUT
import { writeFileSync } from "node:fs";

import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const [url, timeoutS, out] = process.argv.slice(2);
// foxglove-sdk's server takes the protocol under the name foxglove.sdk.v1 only
const client = new FoxgloveClient({ ws: new WebSocket(url, ["foxglove.sdk.v1"]) });
const channels = new Map();
const bySub = new Map();
const got = {};
const decoder = new TextDecoder();
let done = false;

function finish(reason) {
  if (done) return;
  done = true;
  writeFileSync(out, JSON.stringify({ reason, channels: [...channels.values()], messages: got }));
  client.close();
  process.exit(0);
}
setTimeout(() => finish("timeout"), Number(timeoutS) * 1000);
client.on("error", (e) => finish(`error: ${e?.message ?? e}`));
client.on("serverInfo", () => console.log("connected"));
client.on("advertise", (list) => {
  for (const ch of list) {
    channels.set(ch.id, ch);
    bySub.set(client.subscribe(ch.id), ch);
  }
});
client.on("message", ({ subscriptionId, receiveTime, data }) => {
  const ch = bySub.get(subscriptionId);
  const payload = JSON.parse(decoder.decode(data));
  (got[ch.topic] ??= []).push({ receive_ns: String(receiveTime), payload });
  if (ch.topic.endsWith("/status") && ["SAFE", "FAULT"].includes(payload.state)) {
    setTimeout(() => finish(payload.state), 200); // the last samples in flight
  }
});
