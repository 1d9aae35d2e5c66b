// The live view as Foxglove's own protocol client sees it: @foxglove/ws-protocol's FoxgloveClient
// (what Foxglove Studio's WebSocket player is built on) over the `ws` package, for
// tests/test_live_foxglove_ws_protocol.py.
//
//   node watch.mjs --port PORT [--host 127.0.0.1] [--wait-s 30] [--timeout-s 60]
//                  [--get-parameter NAME]... [--ask-on TOPIC]... [--subscribe-parameter NAME]...
//                  [--fetch URI]...
//
// Connects to ws://HOST:PORT offering the subprotocol the library supports
// (FoxgloveClient.SUPPORTED_SUBPROTOCOL), retrying while nothing listens there or the server is
// full (HTTP 503), for up to --wait-s; once it has had serverInfo and the first advertise,
// subscribes to every channel, asks for the parameters (--get-parameter; again after each message
// on an --ask-on topic), subscribes to updates of --subscribe-parameter names and fetches each
// --fetch URI. Prints one JSON line per event on stdout:
//   {"event":"open", "url", "offered", "protocol", "attempts"}
//   {"event":"serverInfo", ...the server's serverInfo}
//   {"event":"advertise", "id", "topic", "encoding", "schemaName", "schemaEncoding", "schema"}
//   {"event":"message", "topic", "timestamp", "payload"}        (payload: JSON-decoded)
//   {"event":"parameterValues", "id", "parameters"}            (an update: no id)
//   {"event":"fetchAssetResponse", "requestId", "uri", "status", "byteLength", "sha256", "error"}
//   {"event":"status" | "unadvertise", ...}
//   {"event":"close", "code", "reason"}  or  {"event":"timeout"}
//   {"event":"error", "message"}
// until the server closes the connection (exit 0) or --timeout-s passes (exit 0). An error event
// (the library's, a payload that is not JSON, a message for no subscription, a request the server
// has no capability for, a refused handshake, no server within --wait-s) exits 1.

import { createHash } from "node:crypto";
import { parseArgs } from "node:util";

// A CommonJS package (its "module" build is not exported to node): node's ESM loader finds no
// named exports in it, so the default import, which is module.exports.
import wsProtocol from "@foxglove/ws-protocol";
import { WebSocket } from "ws";

const { FoxgloveClient } = wsProtocol;

const { values: args } = parseArgs({
  options: {
    host: { type: "string", default: "127.0.0.1" },
    port: { type: "string" },
    "wait-s": { type: "string", default: "30" },
    "timeout-s": { type: "string", default: "60" },
    "get-parameter": { type: "string", multiple: true, default: [] },
    "ask-on": { type: "string", multiple: true, default: [] },
    "subscribe-parameter": { type: "string", multiple: true, default: [] },
    fetch: { type: "string", multiple: true, default: [] },
  },
  strict: true,
});
if (args.port === undefined) {
  process.stderr.write("usage: node watch.mjs --port PORT [options]\n");
  process.exit(2);
}

const url = `ws://${args.host}:${args.port}`;
const offered = [FoxgloveClient.SUPPORTED_SUBPROTOCOL];
const connectDeadline = Date.now() + 1000 * Number(args["wait-s"]);
const textDecoder = new TextDecoder("utf-8", { fatal: true });

let finished = false;

function emit(event, fields) {
  process.stdout.write(JSON.stringify({ event, ...fields }) + "\n");
}

function finish(code) {
  if (finished) {
    return;
  }
  finished = true;
  // Exit once stdout has taken everything written before.
  process.stdout.write("", () => process.exit(code));
}

function fail(message) {
  if (!finished) {
    emit("error", { message });
  }
  finish(1);
}

const timeout = setTimeout(() => {
  emit("timeout", {});
  finish(0);
}, 1000 * Number(args["timeout-s"]));

let attempts = 0;

function connect() {
  attempts += 1;
  const ws = new WebSocket(url, offered);
  const client = new FoxgloveClient({ ws });
  let opened = false;
  let serverInfo;
  let asked = 0;
  const channels = new Map(); // channel id -> channel
  const subscriptions = new Map(); // subscription id -> channel
  const fetches = new Map(); // request id -> URI

  function request() {
    if (args["get-parameter"].length > 0) {
      if (!serverInfo.capabilities.includes("parameters")) {
        fail("getParameters asked for, but the server has no 'parameters' capability");
        return;
      }
      asked += 1;
      client.getParameters(args["get-parameter"], `ask-${asked}`);
    }
  }

  client.on("open", () => {
    opened = true;
    emit("open", { url, offered, protocol: ws.protocol, attempts });
  });
  client.on("error", (error) => {
    if (!opened) {
      // Not listening yet, or refused while full (HTTP 503): try again until --wait-s passes.
      // Anything else (a refused handshake, a subprotocol the client did not offer) is an error.
      const retry =
        error.code === "ECONNREFUSED" || /Unexpected server response: 503$/.test(error.message);
      if (!retry) {
        fail(`${url}: ${error.message}`);
      } else if (Date.now() < connectDeadline) {
        setTimeout(connect, 50);
      } else {
        fail(`no server at ${url} within ${args["wait-s"]} s: ${error.message}`);
      }
      return;
    }
    fail(error.message ?? String(error));
  });
  client.on("close", (event) => {
    if (!opened || finished) {
      return;
    }
    emit("close", { code: event.code, reason: String(event.reason ?? "") });
    clearTimeout(timeout);
    if (serverInfo === undefined) {
      fail("the server closed the connection before its serverInfo");
    } else {
      finish(0);
    }
  });
  client.on("serverInfo", (info) => {
    serverInfo = info;
    const { op: _op, ...rest } = info;
    emit("serverInfo", rest);
  });
  client.on("status", (status) => {
    const { op: _op, ...rest } = status;
    emit("status", rest);
  });
  client.on("advertise", (advertised) => {
    if (serverInfo === undefined) {
      fail("advertise before serverInfo");
      return;
    }
    const first = channels.size === 0;
    for (const channel of advertised) {
      channels.set(channel.id, channel);
      emit("advertise", {
        id: channel.id,
        topic: channel.topic,
        encoding: channel.encoding,
        schemaName: channel.schemaName,
        schemaEncoding: channel.schemaEncoding,
        schema: channel.schema,
      });
      subscriptions.set(client.subscribe(channel.id), channel);
    }
    if (!first) {
      return;
    }
    request();
    if (args["subscribe-parameter"].length > 0) {
      if (!serverInfo.capabilities.includes("parametersSubscribe")) {
        fail("parameter updates asked for, but the server has no 'parametersSubscribe' capability");
        return;
      }
      client.subscribeParameterUpdates(args["subscribe-parameter"]);
    }
    if (args.fetch.length > 0 && !serverInfo.capabilities.includes("assets")) {
      fail("fetchAsset asked for, but the server has no 'assets' capability");
      return;
    }
    args.fetch.forEach((uri, i) => {
      fetches.set(i + 1, uri);
      client.fetchAsset(uri, i + 1);
    });
  });
  client.on("unadvertise", (ids) => {
    emit("unadvertise", { channelIds: ids });
  });
  client.on("message", ({ subscriptionId, timestamp, data }) => {
    const channel = subscriptions.get(subscriptionId);
    if (channel === undefined) {
      fail(`a message for subscription ${subscriptionId}, which this client never made`);
      return;
    }
    const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
    let payload;
    if (channel.encoding === "json") {
      try {
        payload = JSON.parse(textDecoder.decode(bytes));
      } catch (error) {
        fail(`${channel.topic}: payload is not JSON: ${error.message}`);
        return;
      }
    } else {
      payload = { byteLength: bytes.byteLength };
    }
    emit("message", { topic: channel.topic, timestamp: timestamp.toString(), payload });
    if (args["ask-on"].includes(channel.topic)) {
      request();
    }
  });
  client.on("parameterValues", ({ id, parameters }) => {
    emit("parameterValues", { id, parameters });
  });
  client.on("fetchAssetResponse", (response) => {
    const uri = fetches.get(response.requestId);
    if (uri === undefined) {
      fail(`a fetchAssetResponse for request ${response.requestId}, never made`);
      return;
    }
    if (response.status === 0) {
      const { data } = response;
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      emit("fetchAssetResponse", {
        requestId: response.requestId,
        uri,
        status: "success",
        byteLength: bytes.byteLength,
        sha256: createHash("sha256").update(bytes).digest("hex"),
      });
    } else {
      emit("fetchAssetResponse", {
        requestId: response.requestId,
        uri,
        status: "error",
        error: response.error,
      });
    }
  });
  for (const op of ["time", "advertiseServices", "serviceCallResponse", "serviceCallFailure"]) {
    client.on(op, (event) => emit(op, { op: event.op }));
  }
}

connect();
