// What `mcap info` prints, from the MCAP authors' own TypeScript reader (@mcap/core, the library
// Foxglove opens files with): `node mcap_info.mjs FILE.mcap` prints one JSON object.
//
// The file is opened through its summary and index (McapIndexedReader), and every message is
// then read back through the chunk index and decompressed (zstd with fzstd, lz4 refused), so a
// file this reader summarises is one Foxglove can open and play.
import { open } from "node:fs/promises";
import { McapIndexedReader } from "@mcap/core";
import { decompress } from "fzstd";

const path = process.argv[2];
const handle = await open(path, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (data, size) => decompress(data, new Uint8Array(Number(size))) },
});
const counts = new Map();
let bytes = 0;
for await (const message of reader.readMessages()) {
  counts.set(message.channelId, (counts.get(message.channelId) ?? 0) + 1);
  bytes += message.data.byteLength;
}
const channels = [...reader.channelsById.values()].map((c) => ({
  topic: c.topic,
  message_encoding: c.messageEncoding,
  schema: reader.schemasById.get(c.schemaId)?.name ?? "",
  messages: counts.get(c.id) ?? 0,
}));
const attachments = [];
for await (const a of reader.readAttachments()) attachments.push(a.name);
const metadata = [];
for await (const m of reader.readMetadata()) metadata.push(m.name);
const stats = reader.statistics;
console.log(
  JSON.stringify({
    library: reader.header.library,
    profile: reader.header.profile,
    messages: Number(stats?.messageCount ?? 0n),
    read_back: [...counts.values()].reduce((a, b) => a + b, 0),
    payload_bytes: bytes,
    chunks: reader.chunkIndexes.length,
    start_ns: String(stats?.messageStartTime ?? 0n),
    end_ns: String(stats?.messageEndTime ?? 0n),
    channels,
    attachments,
    metadata,
  }),
);
await handle.close();
