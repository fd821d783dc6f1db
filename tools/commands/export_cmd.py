"""`legged-mcl export LOG --mcap OUT.mcap [--encoding json|msgpack]`: a log as MCAP.

One channel per record type (`/odometry`, `/landmarks`, `/truth`, `/scan`,
`/joints`, `/frame`, `/stats`, ...) carrying the records as they are, plus
`/estimate`: the filter's estimate per camera frame or scan, replayed with the
log's recorded settings (a runtime recording's own `estimate` records go to
`/estimate/recorded`) (tools.viewer.timeline; `--no-estimate` leaves it out). Every
channel has a JSON Schema record (schema encoding `jsonschema`) describing its
messages. `json` messages are for Foxglove (raw bytes, a camera frame's
pixels, become base64 strings under `<key>_base64`); `msgpack` messages are for
PlotJuggler and keep bytes as msgpack bin. Log time is the record's `t` in ns.
The header goes into a metadata record named `legged-mcl header`.
"""

import json

from onboard.errors import LeggedMclError
from onboard.logs.log_format import LogReader
from onboard.logs.records import ESTIMATE

from tools.common import atomic_output, for_json, warn_damage

ENCODINGS = ("json", "msgpack")


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--mcap", metavar="OUT.mcap", required=True, help="the MCAP file to write")
    p.add_argument("--encoding", choices=ENCODINGS, default="json", help="message encoding (default json)")
    p.add_argument("--no-estimate", action="store_true", help="do not replay the filter for an /estimate channel")


def json_schema(value):
    """A JSON Schema for a message like `value` (types from the value itself)."""
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float):
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, (bytes, bytearray)):
        return {"type": "string", "contentEncoding": "base64"}
    if isinstance(value, list):
        return {"type": "array", "items": json_schema(value[0]) if value else {}}
    if isinstance(value, dict):
        return {"type": "object", "properties": {str(k): json_schema(v) for k, v in value.items()}}
    return {}


class McapOut:
    """Channels registered on first use, one per topic."""

    def __init__(self, stream, encoding):
        import msgpack
        from mcap.writer import Writer

        self.writer = Writer(stream)
        self.writer.start(profile="", library="legged-mcl")
        self.encoding = encoding
        self.channels = {}
        self.counts = {}
        self._pack = msgpack.Packer(use_bin_type=True).pack

    def write(self, topic, message, t):
        body = for_json(message) if self.encoding == "json" else message
        if topic not in self.channels:
            schema = self.writer.register_schema(name=topic.strip("/"), encoding="jsonschema",
                                                 data=json.dumps(json_schema(body)).encode())
            self.channels[topic] = self.writer.register_channel(topic=topic, message_encoding=self.encoding,
                                                                schema_id=schema)
        data = json.dumps(body, separators=(",", ":")).encode() if self.encoding == "json" else self._pack(body)
        ns = max(int(round(float(t) * 1e9)), 0)
        self.writer.add_message(channel_id=self.channels[topic], log_time=ns, publish_time=ns, data=data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self):
        self.writer.finish()


def export(log, out_path, encoding="json", estimate=True):
    """Write the MCAP (replacing `out_path` only once it is complete); returns
    (message counts per topic, the LogReader: its `warning`). A log whose
    header cannot be read is an error before anything is written."""
    reader = LogReader(log)
    with atomic_output(out_path, "wb") as stream:
        out = McapOut(stream, encoding)
        out.writer.add_metadata("legged-mcl header", {k: v if isinstance(v, str) else json.dumps(v)
                                                      for k, v in for_json(reader.header).items()})
        for rec in reader:  # the robot's own estimates beside the replayed /estimate, to compare
            topic = "/estimate/recorded" if rec["type"] == ESTIMATE else f"/{rec['type']}"
            out.write(topic, {k: v for k, v in rec.items() if k != "type"}, rec["t"])
        if estimate:
            from tools.viewer.timeline import log_timeline

            for f in log_timeline(log).frames:
                out.write("/estimate", {k: f[k] for k in ("x", "y", "theta", "confidence", "n", "ellipse")}
                          | {"error": f["error"], "truth": f["truth"]}, f["t"])
        out.finish()
    return out.counts, reader


def run(args):
    import importlib.util

    if importlib.util.find_spec("mcap") is None:
        raise LeggedMclError("export needs the mcap package: pip install -e '.[tools]'")
    counts, reader = export(args.log, args.mcap, args.encoding, not args.no_estimate)
    summary = ", ".join(f"{topic} {n}" for topic, n in sorted(counts.items()))
    print(f"wrote {args.mcap} ({args.encoding}): {summary}")
    warn_damage(reader)
    return 0
