// Foxglove's own WebSocket client (@foxglove/ws-protocol's FoxgloveClient,
// over the `ws` package) against a live view: it offers the subprotocol
// given (foxglove-sdk's server speaks "foxglove.sdk.v1" only), subscribes to
// every advertised channel and decodes each message with its advertised
// schema (protobuf through the FileDescriptorSet, JSON against its JSON
// Schema). Stops when every channel has `want` messages or after `seconds`.
// Prints one JSON line: {"opened", "error", "channels": {topic: {schema,
// encoding, messages}}, "errors": [...], "samples": {topic: decoded}}.
// Usage: node ws_client.mjs URL SUBPROTOCOL WANT SECONDS
import wsProtocol from "@foxglove/ws-protocol";
import { protobufFromBinaryDescriptor } from "@mcap/support";
import Ajv2020 from "ajv/dist/2020.js";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;  // a CommonJS package: no named ESM exports

const [url, subprotocol, want, seconds] = [process.argv[2], process.argv[3], Number(process.argv[4]),
  Number(process.argv[5])];
const ajv = new Ajv2020({ strict: false, allErrors: true });
const textDecoder = new TextDecoder();
const out = { opened: false, error: null, channels: {}, errors: [], samples: {} };
const bySubscription = new Map();

function decoder(channel) {
  if (channel.schemaEncoding === "protobuf" && channel.encoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(Buffer.from(channel.schema, "base64")).lookupType(channel.schemaName);
    return (data) => type.toObject(type.decode(data), { longs: Number, defaults: true });
  }
  if (channel.schemaEncoding === "jsonschema" && channel.encoding === "json") {
    const validate = ajv.compile(JSON.parse(channel.schema));
    return (data) => {
      const msg = JSON.parse(textDecoder.decode(data));
      if (!validate(msg)) throw new Error(ajv.errorsText(validate.errors));
      return msg;
    };
  }
  throw new Error(`no decoder for ${channel.schemaEncoding}/${channel.encoding}`);
}

function finish() {
  console.log(JSON.stringify(out));
  process.exit(0);
}

const ws = new WebSocket(url, [subprotocol]);
ws.on("unexpected-response", (_req, res) => {
  out.error = `HTTP ${res.statusCode}`;
  finish();
});
const client = new FoxgloveClient({ ws });
client.on("open", () => { out.opened = true; });
client.on("error", (err) => { if (!out.opened) { out.error = String(err?.message ?? err); finish(); } });
client.on("advertise", (channels) => {
  for (const channel of channels) {
    out.channels[channel.topic] = { schema: channel.schemaName, encoding: channel.encoding, messages: 0 };
    bySubscription.set(client.subscribe(channel.id), { channel, decode: decoder(channel) });
  }
});
client.on("message", ({ subscriptionId, data }) => {
  const sub = bySubscription.get(subscriptionId);
  const entry = out.channels[sub.channel.topic];
  try {
    const msg = sub.decode(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
    out.samples[sub.channel.topic] ??= msg;
  } catch (err) {
    if (out.errors.length < 20) out.errors.push(`${sub.channel.topic}: ${err.message}`);
  }
  entry.messages += 1;
  const counts = Object.values(out.channels).map((c) => c.messages);
  if (counts.length > 0 && counts.every((n) => n >= want)) finish();
});
setTimeout(finish, seconds * 1000);
