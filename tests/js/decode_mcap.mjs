// Reads an MCAP file with Foxglove's TypeScript reader (@mcap/core's
// indexed reader, the summary and chunk indexes, as the Foxglove app does;
// @mcap/support's lz4/zstd handlers) and decodes every message with its
// own schema: protobuf through the embedded FileDescriptorSet (protobufjs),
// JSON checked against its JSON Schema (ajv). Prints one JSON line:
// {"channels": {topic: {"schema", "encoding", "messages"}}, "messages": N,
//  "errors": [...], "samples": {topic: first decoded message}}.
// Usage: node decode_mcap.mjs FILE.mcap
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { loadDecompressHandlers, protobufFromBinaryDescriptor } from "@mcap/support";
import Ajv2020 from "ajv/dist/2020.js";

const file = await open(process.argv[2], "r");
const readable = {
  size: async () => BigInt((await file.stat()).size),
  read: async (offset, size) => {
    const buf = Buffer.alloc(Number(size));
    await file.read(buf, 0, Number(size), Number(offset));
    return buf;
  },
};
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers: await loadDecompressHandlers() });
const ajv = new Ajv2020({ strict: false, allErrors: true });
const decoders = new Map();
const textDecoder = new TextDecoder();

function decoderFor(channel) {
  if (decoders.has(channel.id)) return decoders.get(channel.id);
  const schema = reader.schemasById.get(channel.schemaId);
  let decode;
  if (schema.encoding === "protobuf" && channel.messageEncoding === "protobuf") {
    const type = protobufFromBinaryDescriptor(schema.data).lookupType(schema.name);
    decode = (data) => type.toObject(type.decode(data), { longs: Number, defaults: true });
  } else if (schema.encoding === "jsonschema" && channel.messageEncoding === "json") {
    const validate = ajv.compile(JSON.parse(textDecoder.decode(schema.data)));
    decode = (data) => {
      const msg = JSON.parse(textDecoder.decode(data));
      if (!validate(msg)) throw new Error(ajv.errorsText(validate.errors));
      return msg;
    };
  } else {
    throw new Error(`no decoder for ${schema.encoding}/${channel.messageEncoding}`);
  }
  decoders.set(channel.id, { schema: schema.name, encoding: channel.messageEncoding, decode });
  return decoders.get(channel.id);
}

const channels = {};
const samples = {};
const errors = [];
let messages = 0;
for await (const message of reader.readMessages()) {
  const channel = reader.channelsById.get(message.channelId);
  const entry = (channels[channel.topic] ??= { schema: "", encoding: "", messages: 0 });
  try {
    const d = decoderFor(channel);
    const decoded = d.decode(message.data);
    entry.schema = d.schema;
    entry.encoding = d.encoding;
    samples[channel.topic] ??= decoded;
  } catch (err) {
    if (errors.length < 20) errors.push(`${channel.topic} @${message.logTime}: ${err.message}`);
  }
  entry.messages += 1;
  messages += 1;
}
await file.close();
console.log(JSON.stringify({ channels, messages, errors, samples }));
