// Foxglove's own WebSocket protocol client (@foxglove/ws-protocol), offering only the classic
// subprotocol foxglove.websocket.v1, as Lichtblick and older Foxglove Studio releases do.
// nodes/cardiotwin/tests/liveview.rs runs it against a live session:
//
//   node client.mjs ws://127.0.0.1:PORT TIMEOUT_S
//
// It asks for the parameters the moment it is connected, subscribes to the heart, the baseline
// ECG plot and the diagnosis log, sets solver.conductivity_scale to 1.5, and prints one JSON
// line per step on stdout ("subscribed", "parameters", "set", then "done" or "timeout").
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

// The package is CommonJS: its classes come off the default export.
const { FoxgloveClient } = wsProtocol;

const [url, timeoutS] = [process.argv[2], Number(process.argv[3] ?? 120)];
const say = (event, fields = {}) => console.log(JSON.stringify({ event, ...fields }));
const ws = new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const wanted = ["/cardiotwin/heart", "/cardiotwin/ecg_plot", "/cardiotwin/diagnosis_log"];
const channels = new Map();
const topicOf = new Map();
const got = { heart: 0, heartPoints: 0, ecg: 0, ecgLeads: [], diagnosis: 0, diagnosisLine: "" };
const statuses = [];
let subscribed = false;
let set = null;
const decoder = new TextDecoder();

const finish = (event, code) => {
  say(event, { protocol: ws.protocol, got, set, statuses });
  client.close();
  process.exit(code);
};
setTimeout(() => finish("timeout", 1), timeoutS * 1000);

client.on("error", (e) => say("error", { message: String(e?.message ?? e) }));
client.on("close", () => finish("closed", 1));
client.on("open", () => {
  say("open", { protocol: ws.protocol });
  client.getParameters([], "first");
});
client.on("status", (s) => statuses.push(s.message));
client.on("advertise", (list) => {
  for (const c of list) channels.set(c.topic, c);
  if (!subscribed && wanted.every((t) => channels.has(t))) {
    subscribed = true;
    for (const t of wanted) {
      const c = channels.get(t);
      topicOf.set(client.subscribe(c.id), { topic: t, encoding: c.encoding, schema: c.schemaName });
    }
    say("subscribed", { channels: channels.size });
  }
});
client.on("parameterValues", ({ parameters, id }) => {
  const value = (name) => parameters.find((p) => p.name === name)?.value;
  if (id === "first") {
    const nodes = [...new Set(parameters.map((p) => p.name.split(".")[0]))].sort();
    say("parameters", {
      count: parameters.length,
      nodes,
      conductivity_scale: value("solver.conductivity_scale"),
      subject: value("anatomy.subject"),
    });
    client.setParameters([{ name: "solver.conductivity_scale", value: 1.5 }], "set");
  } else if (id === "set") {
    set = { conductivity_scale: value("solver.conductivity_scale") };
    say("set", set);
  }
  check();
});
client.on("message", ({ subscriptionId, data }) => {
  const sub = topicOf.get(subscriptionId);
  if (!sub) return;
  const v = JSON.parse(decoder.decode(data));
  if (sub.topic === "/cardiotwin/heart") {
    got.heart += 1;
    got.heartPoints = Math.floor((Buffer.from(v.data, "base64").length) / v.point_stride);
  } else if (sub.topic === "/cardiotwin/ecg_plot") {
    got.ecg += 1;
    got.ecgLeads = Object.keys(v).filter((k) => typeof v[k] === "number" && k !== "t_ms");
  } else {
    got.diagnosis += 1;
    got.diagnosisLine = v.message;
  }
  check();
});

function check() {
  if (set && got.heart >= 2 && got.ecg >= 100 && got.diagnosis >= 1) finish("done", 0);
}
