"""`legged-mcl export LOG --mcap OUT.mcap [--encoding json|msgpack]`: a log as MCAP
that Foxglove and PlotJuggler open as they are (docs/log-format.md, "MCAP export").

Two kinds of channel:
- Foxglove's well-known messages (tools.foxglove; JSON, always): `/foxglove/estimate`
  and `/foxglove/truth` (PoseInFrame), `/foxglove/particles` (PosesInFrame),
  `/foxglove/scan` (LaserScan), `/foxglove/camera` (RawImage, rgb8),
  `/foxglove/scene` (SceneUpdate: the field or map, landmarks labelled),
  `/foxglove/observations` (SceneUpdate: the frame's observation rays), `/tf`
  (FrameTransforms: field -> robot -> camera / laser, field -> truth) and
  `/foxglove/log` (Log: errors, disturbances, safety events, gaps, control).
- Our own records as they are, under `/<type>` (`/odometry`, `/landmarks`, `/frame`,
  `/stats`, ...), in `--encoding` (json for Foxglove, msgpack for PlotJuggler), and
  `/estimate`: the filter's estimate per camera frame or scan, replayed with the log's
  recorded settings (tools.viewer.timeline; a runtime recording's own estimates go to
  `/estimate/recorded`). Each channel's JSON Schema is the union of its messages'
  shapes (read in a first pass), so every message matches it.

Messages are written in log-time order (the record's `t`, in ns; a log whose clock
steps back keeps the last time, counted as `held`). The header goes into a metadata
record named `legged-mcl header`. `--no-estimate` leaves the replay out, and with it
every channel that needs the filter's pose.
"""

import heapq
import json
import os

from onboard.errors import LeggedMclError
from onboard.logs.log_format import LogReader, wall_clock_start
from onboard.logs.records import ESTIMATE, FRAME, SCAN, STATS, TRUTH

from tools.common import atomic_output, for_json, refuse_existing, warn_damage
from tools.foxglove import messages as fx
from tools.foxglove.schemas import channel_schema

ENCODINGS = ("json", "msgpack")


def add_arguments(p):
    p.add_argument("log", metavar="LOG")
    p.add_argument("--mcap", metavar="OUT.mcap", required=True, help="the MCAP file to write")
    p.add_argument("--encoding", choices=ENCODINGS, default="json",
                   help="our own records' encoding (default json; Foxglove's channels are always json)")
    p.add_argument("--no-estimate", action="store_true", help="do not replay the filter (no /estimate, robot frame)")
    p.add_argument("--force", action="store_true", help="replace OUT.mcap if it exists")
    p.add_argument("--map", metavar="YAML", help="a laser robot's log: use this map instead of the log's (moved, "
                                                "or recorded on another machine)")


# -- JSON Schemas of our own records: the union of every message's shape ---------------------
BINARY = {"description": "raw bytes (msgpack bin)"}  # no JSON type describes them; any value passes


def shape(value):
    """The JSON Schema of one value, types as lists (merged, then finished by `finish`)."""
    if value is None:
        return {"type": ["null"]}
    if isinstance(value, bool):
        return {"type": ["boolean"]}
    if isinstance(value, int):
        return {"type": ["integer"]}
    if isinstance(value, float):
        return {"type": ["number"]}
    if isinstance(value, str):
        return {"type": ["string"]}
    if isinstance(value, (bytes, bytearray)):
        return dict(BINARY)
    if isinstance(value, (list, tuple)):
        out = {"type": ["array"]}
        for v in value:
            out = merge(out, {"type": ["array"], "items": shape(v)})
        return out
    if isinstance(value, dict):
        return {"type": ["object"], "properties": {str(k): shape(v) for k, v in value.items()}}
    return {}


def merge(a, b):
    """The schema both `a`'s and `b`'s values match (a schema without a type matches anything)."""
    if "type" not in a or "type" not in b:
        return a if "type" not in a else b
    out = {"type": sorted(set(a["type"]) | set(b["type"]))}
    if "properties" in a or "properties" in b:
        pa, pb = a.get("properties", {}), b.get("properties", {})
        out["properties"] = {k: merge(pa[k], pb[k]) if k in pa and k in pb else pa.get(k, pb.get(k))
                             for k in dict.fromkeys([*pa, *pb])}
    if "items" in a or "items" in b:
        out["items"] = merge(a["items"], b["items"]) if "items" in a and "items" in b else a.get("items", b.get("items"))
    return out


def finish(schema):
    """A merged schema as JSON Schema: an integer among numbers is a number; one type a string."""
    out = dict(schema)
    if "type" in out:
        types = [t for t in out["type"] if not (t == "integer" and "number" in out["type"])]
        out["type"] = types[0] if len(types) == 1 else types
    if "properties" in out:
        out["properties"] = {k: finish(v) for k, v in out["properties"].items()}
    if "items" in out:
        out["items"] = finish(out["items"])
    return out


# -- the messages, in time order ---------------------------------------------------------------
OWN, FOXGLOVE = "own", "foxglove"


def own_topic(rec):
    return "/estimate/recorded" if rec["type"] == ESTIMATE else f"/{rec['type']}"


def record_messages(reader, settings, world, epoch=0.0):
    """(t, kind, topic, schema or None, message) for each record: the record itself, and
    the Foxglove messages it makes. The world first, at the first record's time. `epoch`
    (s since 1970): the wall clock at loop time 0, added to every message's time."""
    first, safety = True, 0  # the loop starts ok
    for rec in reader:
        t = epoch + rec["t"]
        if first:
            first = False
            if world is not None:
                yield t, FOXGLOVE, "/foxglove/scene", "foxglove.SceneUpdate", fx.world_scene(t, world)
            if settings.kind == "laser":
                lx, ly, lth = settings.robot.scan.model.laser_pose
                yield t, FOXGLOVE, "/tf", "foxglove.FrameTransforms", fx.frame_transforms(
                    [fx.planar_transform(t, "robot", "laser", lx, ly, lth)])
        yield t, OWN, own_topic(rec), None, {k: v for k, v in rec.items() if k != "type"}
        kind = rec["type"]
        if kind == TRUTH:
            yield t, FOXGLOVE, "/foxglove/truth", "foxglove.PoseInFrame", fx.pose_in_frame(t, rec["x"], rec["y"], rec["theta"])
            yield t, FOXGLOVE, "/tf", "foxglove.FrameTransforms", fx.frame_transforms(
                [fx.planar_transform(t, "field", "truth", rec["x"], rec["y"], rec["theta"])])
        elif kind == FRAME:
            yield t, FOXGLOVE, "/foxglove/camera", "foxglove.RawImage", fx.raw_image(t, rec)
            yield t, FOXGLOVE, "/tf", "foxglove.FrameTransforms", fx.frame_transforms(
                [fx.camera_transform(t, settings.robot.camera, rec.get("pan", 0.0), rec.get("tilt", 0.0))])
        elif kind == SCAN:
            yield t, FOXGLOVE, "/foxglove/scan", "foxglove.LaserScan", fx.laser_scan(t, rec)
        log = fx.record_log(t, rec)
        if kind == STATS and isinstance(rec.get("stats"), dict):
            log = fx.safety_log(t, safety, rec["stats"].get("safety_state"))
            safety = rec["stats"]["safety_state"] if log is not None else safety
        if log is not None:
            yield t, FOXGLOVE, "/foxglove/log", "foxglove.Log", log


def estimate_body(f):
    """Our `/estimate` message of a replayed frame (tools.viewer.timeline)."""
    return {k: f[k] for k in ("x", "y", "theta", "confidence", "n", "ellipse", "error", "truth")}


def estimate_messages(frames, epoch=0.0):
    """(t, kind, topic, schema, message) for each replayed frame: our /estimate, the
    pose, particles, observation rays and the field -> robot transform (times + `epoch`)."""
    for f in frames:
        t = epoch + f["t"]
        yield t, OWN, "/estimate", None, estimate_body(f)
        yield t, FOXGLOVE, "/tf", "foxglove.FrameTransforms", fx.frame_transforms(
            [fx.planar_transform(t, "field", "robot", f["x"], f["y"], f["theta"])])
        yield t, FOXGLOVE, "/foxglove/estimate", "foxglove.PoseInFrame", fx.pose_in_frame(t, f["x"], f["y"], f["theta"])
        p = f["particles"]
        yield t, FOXGLOVE, "/foxglove/particles", "foxglove.PosesInFrame", fx.poses_in_frame(t, p["x"], p["y"], p["theta"])
        yield t, FOXGLOVE, "/foxglove/observations", "foxglove.SceneUpdate", fx.observation_scene(t, f["observations"])


def messages(reader, settings, world, frames, epoch=0.0):
    """Every message of the export in time order (records and the replay merged: both
    are in time order, and a record comes before the estimate it gave), stamped `epoch` + loop time."""
    return heapq.merge(record_messages(reader, settings, world, epoch), estimate_messages(frames, epoch),
                       key=lambda m: m[0])



class McapOut:
    """Channels registered on first use, one per topic; log times never decrease."""

    def __init__(self, stream, encoding, own_schemas):
        import msgpack
        from mcap.writer import Writer

        self.writer = Writer(stream, enable_data_crcs=True)
        self.writer.start(profile="", library="legged-mcl")
        self.encoding, self.own_schemas = encoding, own_schemas
        self.channels, self.counts = {}, {}
        self.held = 0  # messages whose time was before the last one written (a clock that stepped back)
        self._last = 0
        self._pack = msgpack.Packer(use_bin_type=True).pack

    def _channel(self, topic, schema_name, encoding):
        if topic not in self.channels:
            name, schema = channel_schema(topic, schema_name, self.own_schemas)
            sid = self.writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self.channels[topic] = self.writer.register_channel(topic=topic, message_encoding=encoding, schema_id=sid)
        return self.channels[topic]

    def write(self, t, kind, topic, schema_name, message):
        own_msgpack = kind == OWN and self.encoding == "msgpack"
        channel = self._channel(topic, schema_name, "msgpack" if own_msgpack else "json")
        data = self._pack(message) if own_msgpack else \
            json.dumps(for_json(message) if kind == OWN else message, separators=(",", ":"), allow_nan=False).encode()
        ns = fx.nanoseconds(t)
        if ns < self._last:
            self.held += 1
            ns = self._last
        self._last = ns
        self.writer.add_message(channel_id=channel, log_time=ns, publish_time=ns, data=data)
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def finish(self):
        self.writer.finish()


def own_schemas(log, frames, encoding):
    """Each own topic's schema: the union over the log's records (and the replayed
    estimates) as they will be encoded."""
    schemas = {}
    if frames:
        schemas["/estimate"] = shape(for_json(estimate_body(frames[0])))
    for f in frames[1:]:  # the estimates' shape varies only in the truth and error (None or numbers)
        schemas["/estimate"] = merge(schemas["/estimate"], shape({"error": f["error"], "truth": f["truth"]}))
    for rec in LogReader(log):
        body = {k: v for k, v in rec.items() if k != "type"}
        s = shape(for_json(body) if encoding == "json" else body)
        topic = own_topic(rec)
        schemas[topic] = merge(schemas[topic], s) if topic in schemas else s
    return {topic: finish(s) for topic, s in schemas.items()}


def export(log, out_path, encoding="json", estimate=True, map_path=None, force=False):
    """Write the MCAP (replacing `out_path` only once it is complete); returns
    (message counts per topic, the LogReader: its `warning`, McapOut: its `held`).
    A log whose header cannot be read is an error before anything is written."""
    from onboard.runtime.settings import settings_from_header, with_overrides
    from tools.viewer.timeline import log_timeline, world_of_settings

    reader = LogReader(log)
    if estimate:
        timeline = log_timeline(log, map_path=map_path)
        settings, world, frames = timeline.settings, timeline.world, timeline.frames
    else:
        settings = with_overrides(settings_from_header(reader.header, where=f"{log}: header"), map=map_path)
        # no replay, so no map is needed: an imported log that names none is exported without its scene
        world = world_of_settings(settings) if settings.kind != "laser" or settings.map else None
        frames = []
    schemas = own_schemas(log, frames, encoding)
    with atomic_output(out_path, "wb", force=force) as stream:
        out = McapOut(stream, encoding, schemas)
        out.writer.add_metadata("legged-mcl header", {k: v if isinstance(v, str) else json.dumps(v)
                                                      for k, v in for_json(reader.header).items()})
        for m in messages(reader, settings, world, frames, wall_clock_start(reader.header) or 0.0):
            out.write(*m)
        out.finish()
    return out.counts, reader, out


def run(args):
    import importlib.util

    if importlib.util.find_spec("mcap") is None:
        raise LeggedMclError("export needs the mcap package: pip install -e '.[tools]'")
    refuse_existing(args.mcap, args.force)  # before the replay, not after it
    counts, reader, out = export(args.log, args.mcap, args.encoding, not args.no_estimate, args.map, args.force)
    summary = ", ".join(f"{topic} {n}" for topic, n in sorted(counts.items()))
    size = os.path.getsize(args.mcap) / 1e6
    print(f"wrote {args.mcap} ({size:.1f} MB; own records {args.encoding}, Foxglove's channels json): {summary}")
    if out.held:
        print(f"warning: {out.held} messages were older than one before them (the log's clock stepped back): "
              "written at the last time", flush=True)
    warn_damage(reader)
    return 0
