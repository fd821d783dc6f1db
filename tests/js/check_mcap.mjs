// An independent reader for tests/test_foxglove.py: reads an MCAP file with
// npm's @mcap/core, every CRC checked (chunks, the data section, the summary),
// and prints a JSON summary: messages per topic, schema names, encodings, and
// whether log times never decrease. Usage: node check_mcap.mjs FILE.mcap
import { readFileSync } from "node:fs";
import { McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";

const data = readFileSync(process.argv[2]);
const reader = new McapStreamReader({
  validateCrcs: true,
  decompressHandlers: { zstd: (buffer, size) => decompress(buffer, new Uint8Array(Number(size))) },
});
reader.append(new Uint8Array(data.buffer, data.byteOffset, data.byteLength));
const schemas = new Map(), channels = new Map(), counts = {};
let last = -1n, ordered = true, messages = 0, ended = false, records = 0;
for (let rec; (rec = reader.nextRecord()) !== undefined; ) {
  records += 1;
  if (rec.type === "Schema") schemas.set(rec.id, { name: rec.name, encoding: rec.encoding });
  else if (rec.type === "Channel") channels.set(rec.id, rec);
  else if (rec.type === "Message") {
    const topic = channels.get(rec.channelId).topic;
    counts[topic] = (counts[topic] || 0) + 1;
    if (rec.logTime < last) ordered = false;
    last = rec.logTime;
    messages += 1;
  } else if (rec.type === "Footer") ended = true;
}
if (!reader.done()) throw new Error("the reader did not reach the end of the file");
const topics = {};
for (const c of channels.values()) {
  const s = schemas.get(c.schemaId);
  topics[c.topic] = { schema: s ? s.name : null, schemaEncoding: s ? s.encoding : null,
                      messageEncoding: c.messageEncoding };
}
console.log(JSON.stringify({ messages, counts, topics, ordered, ended, records }));
