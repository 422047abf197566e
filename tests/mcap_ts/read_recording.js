// Opens an HMan recording with the TypeScript MCAP reader (@mcap/core, indexed API) and prints
// what it found as one JSON object: per-topic message counts, schema names and encodings, the
// first message of each topic (JSON parsed; ros2msg/cdr decoded with Foxglove's own
// @foxglove/rosmsg parser and @foxglove/rosmsg2-serialization reader, as Foxglove does), the
// number of samples in all batches of each CDR topic, metadata and attachment names/sizes.
// Run by tests/test_recording_interop.py:  node read_recording.js FILE.mcap
"use strict";

const fs = require("node:fs/promises");
const { McapIndexedReader } = require("@mcap/core");
const { decompress } = require("fzstd");
const { parse: parseMsg } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");

// typed arrays and bigints → plain JSON values
function plain(v) {
  if (typeof v === "bigint") return Number(v);
  if (ArrayBuffer.isView(v)) return Array.from(v, plain);
  if (Array.isArray(v)) return v.map(plain);
  if (v && typeof v === "object") return Object.fromEntries(Object.entries(v).map(([k, x]) => [k, plain(x)]));
  return v;
}

async function main() {
  const path = process.argv[2];
  const fh = await fs.open(path, "r");
  const size = (await fh.stat()).size;
  const readable = {
    size: async () => BigInt(size),
    read: async (offset, length) => {
      const buf = new Uint8Array(Number(length));
      const { bytesRead } = await fh.read(buf, 0, Number(length), Number(offset));
      if (bytesRead !== Number(length)) throw new Error(`short read at ${offset}`);
      return buf;
    },
  };
  const reader = await McapIndexedReader.Initialize({
    readable,
    decompressHandlers: {
      zstd: (buffer, decompressedSize) => decompress(buffer, new Uint8Array(Number(decompressedSize))),
    },
  });
  const text = new TextDecoder();
  const readers = new Map();
  const decode = (ch, data) => {
    if (ch.messageEncoding === "json") return JSON.parse(text.decode(data));
    let r = readers.get(ch.id);
    if (!r) {
      const schema = reader.schemasById.get(ch.schemaId);
      r = new MessageReader(parseMsg(text.decode(schema.data), { ros2: true }));
      readers.set(ch.id, r);
    }
    return r.readMessage(data);
  };
  const samples = {};
  const counts = {};
  const first = {};
  let lastLogTime = 0n;
  let ordered = true;
  for await (const msg of reader.readMessages({ validateCrcs: true })) {
    const ch = reader.channelsById.get(msg.channelId);
    counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
    const m = decode(ch, msg.data);
    if (!(ch.topic in first)) first[ch.topic] = plain(m);
    if (ch.messageEncoding === "cdr") {
      const n = (m.t ?? m.cycle).length;
      samples[ch.topic] = (samples[ch.topic] ?? 0) + n;
    }
    if (msg.logTime < lastLogTime) ordered = false;
    lastLogTime = msg.logTime;
  }
  const channels = {};
  for (const ch of reader.channelsById.values()) {
    const schema = reader.schemasById.get(ch.schemaId);
    channels[ch.topic] = {
      messageEncoding: ch.messageEncoding,
      schemaName: schema?.name ?? "",
      schemaEncoding: schema?.encoding ?? "",
      schemaTitle:
        schema && schema.encoding === "jsonschema" ? JSON.parse(text.decode(schema.data)).title : schema?.name ?? "",
    };
  }
  const metadata = {};
  for await (const m of reader.readMetadata()) metadata[m.name] = Object.fromEntries(m.metadata);
  const attachments = {};
  for await (const a of reader.readAttachments({ validateCrcs: true })) attachments[a.name] = a.data.length;
  await fh.close();
  const stats = reader.statistics;
  console.log(
    JSON.stringify({
      library: reader.header.library,
      messageCount: stats ? Number(stats.messageCount) : null,
      counts,
      channels,
      first,
      samples,
      metadata,
      attachments,
      ordered,
    }),
  );
}

main().catch((err) => {
  console.error(`read_recording.js: ${err.stack ?? err}`);
  process.exit(1);
});
