// A viewer's side of belt_live, with Foxglove's own code: @foxglove/ws-protocol's FoxgloveClient
// speaks the protocol, @foxglove/cdr's CdrReader decodes the ROS 2 messages, `ws` is the
// WebSocket (Node.js 20 has none built in). Run by tests/e2e/test_live_client.py:
//
//   node client.js URL OUT.json [STATES_BEFORE_SWAP] [STATES_AFTER_SWAP] [TIMEOUT_S]
//
// It subscribes to the joint state, both command topics and /diagnostics, decodes every
// message, sets belt_plant.active_controller to smc after STATES_BEFORE_SWAP states, reads the
// parameter back, collects STATES_AFTER_SWAP more states and writes what it saw to OUT.json
// (stamps as decimal strings: a nanosecond count does not fit a double). Exit 0 when done,
// 3 on the timeout, 2 on a connection error; nothing is judged here, the test compares.
'use strict';

const fs = require('fs');
const { FoxgloveClient } = require('@foxglove/ws-protocol');
const { CdrReader } = require('@foxglove/cdr');
const WebSocket = require('ws');

const [url, outPath] = process.argv.slice(2, 4);
const before = Number(process.argv[4] || 1000);
const after = Number(process.argv[5] || 1000);
const timeoutS = Number(process.argv[6] || 90);
if (!url || !outPath) {
  console.error('usage: node client.js URL OUT.json [BEFORE] [AFTER] [TIMEOUT_S]');
  process.exit(2);
}

// FoxgloveClient.SUPPORTED_SUBPROTOCOL is foxglove.websocket.v1 (ws-protocol 0.8.0); the
// foxglove-sdk server accepts foxglove.sdk.v1 only, the same protocol under its new name.
const protocols = [FoxgloveClient.SUPPORTED_SUBPROTOCOL, 'foxglove.sdk.v1'];
const ws = new WebSocket(url, protocols);
const client = new FoxgloveClient({ ws });

const WANT = ['/belt/joint_state', '/belt/mpc/torque_cmd', '/belt/smc/torque_cmd',
  '/diagnostics'];
const out = {
  url, protocol: null, serverInfo: null, channels: {}, services: [], statuses: [],
  states: [], commands: { mpc: [], smc: [] }, diagnostics: [], swap: null, readBack: null,
  done: false,
};
const topicOfSub = new Map();
const schemaOfSub = new Map();

function stamp(reader) {
  const sec = BigInt(reader.int32());
  const nanosec = BigInt(reader.uint32());
  reader.string(); // frame_id
  return (sec * 1000000000n + nanosec).toString();
}

function decodeJointState(view) {
  const r = new CdrReader(view);
  const s = stamp(r);
  const name = r.stringArray(r.sequenceLength());
  const position = Array.from(r.float64Array(r.sequenceLength()));
  const velocity = Array.from(r.float64Array(r.sequenceLength()));
  const effort = Array.from(r.float64Array(r.sequenceLength()));
  return { stamp: s, name, position, velocity, effort };
}

function decodeWrench(view) {
  const r = new CdrReader(view);
  const s = stamp(r);
  const force = [r.float64(), r.float64(), r.float64()];
  const torque = [r.float64(), r.float64(), r.float64()];
  return { stamp: s, force, torque };
}

function decodeDiagnostics(view) {
  const r = new CdrReader(view);
  const s = stamp(r);
  const n = r.sequenceLength();
  const status = [];
  for (let i = 0; i < n; i++) {
    const level = r.uint8();
    const name = r.string();
    const message = r.string();
    r.string(); // hardware_id
    const values = {};
    const m = r.sequenceLength();
    for (let j = 0; j < m; j++) {
      const key = r.string();
      values[key] = r.string();
    }
    status.push({ level, name, message, values });
  }
  return { stamp: s, status };
}

const DECODERS = {
  'sensor_msgs/msg/JointState': decodeJointState,
  'geometry_msgs/msg/WrenchStamped': decodeWrench,
  'diagnostic_msgs/msg/DiagnosticArray': decodeDiagnostics,
};

function finish(code) {
  out.done = code === 0;
  fs.writeFileSync(outPath, JSON.stringify(out));
  try { client.close(); } catch (e) { /* already closed */ }
  process.exit(code);
}

const timer = setTimeout(() => {
  console.error(`timed out after ${timeoutS} s: ${out.states.length} states, swap ` +
                JSON.stringify(out.swap));
  finish(3);
}, timeoutS * 1000);

ws.on('upgrade', (res) => { out.protocol = res.headers['sec-websocket-protocol'] || null; });
client.on('error', (err) => {
  console.error(`connection error: ${err && err.message ? err.message : err}`);
  clearTimeout(timer);
  finish(2);
});
client.on('close', () => { if (!out.done) { clearTimeout(timer); finish(2); } });
client.on('serverInfo', (info) => { out.serverInfo = info; });
client.on('status', (st) => { out.statuses.push(st); });
client.on('advertiseServices', (services) => { out.services.push(...services); });
client.on('advertise', (channels) => {
  for (const ch of channels) {
    out.channels[ch.topic] = { encoding: ch.encoding, schemaName: ch.schemaName,
      schemaEncoding: ch.schemaEncoding };
    if (WANT.includes(ch.topic)) {
      const sub = client.subscribe(ch.id);
      topicOfSub.set(sub, ch.topic);
      schemaOfSub.set(sub, ch.schemaName);
    }
  }
});

let swapAt = null; // states received when the swap was answered
client.on('parameterValues', (event) => {
  if (event.id === 'swap') {
    out.swap = { answer: event.parameters, statesBefore: out.states.length,
      wallMs: Date.now() };
    swapAt = out.states.length;
    client.getParameters(['belt_plant.active_controller'], 'readBack');
  } else if (event.id === 'readBack') {
    out.readBack = event.parameters;
  }
});

client.on('message', ({ subscriptionId, timestamp, data }) => {
  const topic = topicOfSub.get(subscriptionId);
  const decode = DECODERS[schemaOfSub.get(subscriptionId)];
  if (!topic || !decode) return;
  const msg = decode(data);
  msg.logTime = timestamp.toString();
  if (topic === '/belt/joint_state') {
    out.states.push(msg);
    if (out.states.length === before && out.swap === null) {
      client.setParameters([{ name: 'belt_plant.active_controller', value: 'smc' }], 'swap');
    }
    if (swapAt !== null && out.readBack !== null && out.states.length >= swapAt + after) {
      clearTimeout(timer);
      finish(0);
    }
  } else if (topic === '/diagnostics') {
    out.diagnostics.push(msg);
  } else {
    out.commands[topic.split('/')[2]].push(msg);
  }
});
