"""A robot's telemetry (docs/telemetry.md) as Foxglove messages: the same topics and
schemas `export --mcap` writes for a log, so one layout (docs/foxglove-layout.json)
serves both. Pure: `LiveScene.messages(topic, payload, t)` gives (topic, schema
name, JSON bytes) triples; `legged-mcl bridge foxglove` does the I/O.

What telemetry does not carry is left out: the camera's image and its transform (the
robot sends a segmented thumbnail instead: `/foxglove/thumbnail`), and the raw
records (`/odometry`, `/landmarks`, ...).
"""

import json
import math

from onboard.logs.records import ERROR

from tools.foxglove import messages as fx

# our own topics, as the export writes them from a log (the layout plots these)
OWN_SCHEMAS = {
    "/estimate": {"type": "object", "properties": {
        "x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"},
        "confidence": {"type": "number"}, "error": {"type": ["number", "null"]}, "n": {"type": "integer"}}},
    "/stats": {"type": "object", "properties": {"stats": {"type": "object",
                                                          "additionalProperties": {"type": ["number", "null"]}}}},
}
TOPICS = {  # every topic the conversion gives, with its schema (None: ours, OWN_SCHEMAS)
    "/estimate": None, "/stats": None, "/foxglove/estimate": "foxglove.PoseInFrame",
    "/foxglove/truth": "foxglove.PoseInFrame", "/foxglove/particles": "foxglove.PosesInFrame",
    "/foxglove/observations": "foxglove.SceneUpdate", "/foxglove/scene": "foxglove.SceneUpdate",
    "/foxglove/scan": "foxglove.LaserScan", "/tf": "foxglove.FrameTransforms", "/foxglove/log": "foxglove.Log",
    "/foxglove/thumbnail": "foxglove.RawImage",
}


def number(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


class LiveScene:
    """What the messages so far have told: the world, the landmarks' ids by index, the
    truth, the safety state. Bad payloads give no message (ValueError, counted by the
    caller), never a crash."""

    def __init__(self, map_path=None):
        self.map_path = map_path
        self.world = None
        self.world_scene = None
        self.landmark_ids = []
        self.safety = 0
        self.refused_map = None
        self.laser_pose = None

    def messages(self, topic, payload, t):
        """[(topic, schema name or None for our own, JSON bytes)] for one telemetry message;
        ValueError when it cannot be converted (a missing or mistyped field, a number that
        is not finite: JSON has none)."""
        handler = getattr(self, "_" + topic, None)
        if handler is None:
            return []
        try:
            return [(fox_topic, schema, json.dumps(message, separators=(",", ":"), allow_nan=False).encode())
                    for fox_topic, schema, message in handler(payload, t)]
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as e:
            raise ValueError(f"{topic}: {type(e).__name__}: {e}") from None

    def _pose(self, p, t):
        x, y, theta = float(p["x"]), float(p["y"]), float(p["theta"])
        yield "/estimate", None, {"x": x, "y": y, "theta": theta, "confidence": number(p.get("confidence")) or 0.0,
                                  "error": number(p.get("error")), "n": int(p.get("cycle", 0))}  # error: with truth
        yield "/foxglove/estimate", "foxglove.PoseInFrame", fx.pose_in_frame(t, x, y, theta)
        yield "/tf", "foxglove.FrameTransforms", fx.frame_transforms([fx.planar_transform(t, "field", "robot", x, y, theta)])

    def _truth(self, p, t):
        truth = (float(p["x"]), float(p["y"]), float(p["theta"]))
        yield "/foxglove/truth", "foxglove.PoseInFrame", fx.pose_in_frame(t, *truth)
        yield "/tf", "foxglove.FrameTransforms", fx.frame_transforms([fx.planar_transform(t, "field", "truth", *truth)])

    def _particles(self, p, t):
        yield "/foxglove/particles", "foxglove.PosesInFrame", fx.poses_in_frame(
            t, [float(v) for v in p["x"]], [float(v) for v in p["y"]], [float(v) for v in p["theta"]])

    def _observations(self, p, t):
        obs = []
        for i, b, d in zip(p["landmark"], p["bearing"], p["distance"]):
            lid = self.landmark_ids[i] if isinstance(i, int) and 0 <= i < len(self.landmark_ids) else i
            obs.append({"landmark": lid, "bearing": number(b), "distance": number(d)})
        yield "/foxglove/observations", "foxglove.SceneUpdate", fx.observation_scene(t, obs)

    def _scan(self, p, t):
        yield "/foxglove/scan", "foxglove.LaserScan", fx.laser_scan(t, {
            "angle_min": float(p["angle_min"]), "angle_increment": float(p["angle_increment"]),
            "ranges": [float(r) for r in p["ranges"]], "reflector": p.get("reflector")})

    def _stats(self, p, t):
        stats = {k: number(v) for k, v in p.items() if k not in ("schema", "t")}
        yield "/stats", None, {"stats": stats}
        log = fx.safety_log(t, self.safety, p.get("safety_state"))
        if log is not None:
            self.safety = p["safety_state"]
            yield "/foxglove/log", "foxglove.Log", log

    def _error(self, p, t):
        yield "/foxglove/log", "foxglove.Log", fx.record_log(t, dict(p, type=ERROR))

    def _static(self, p, t):
        from tools.viewer.timeline import world_of_static

        if self.world is None:
            self.world, refused = world_of_static(p, self.map_path)
            self.refused_map = refused or self.refused_map
            if self.world is not None:
                self.world_scene = fx.world_scene(t, self.world)
                self.landmark_ids = [lm["id"] for lm in self.world.get("landmarks", [])]
        pose = (((p.get("robot") or {}).get("scan") or {}).get("model") or {}).get("laser_pose") if p.get("map") else None
        if isinstance(pose, list) and len(pose) == 3:
            yield "/tf", "foxglove.FrameTransforms", fx.frame_transforms(
                [fx.planar_transform(t, "robot", "laser", *map(float, pose))])
        if self.world_scene is not None:  # again with every `static`: for viewers that joined late
            yield "/foxglove/scene", "foxglove.SceneUpdate", self.world_scene

    def _thumbnail(self, p, t):
        import numpy as np

        from tools.frames import segmented_rgb

        w, h, names = int(p["width"]), int(p["height"]), [str(n) for n in p["names"]]
        classes = np.asarray(p["classes"], np.int64)
        if classes.shape != (w * h,) or classes.min(initial=0) < 0 or classes.max(initial=0) >= len(names):
            raise ValueError("classes do not fit width x height x names")
        yield "/foxglove/thumbnail", "foxglove.RawImage", fx.rgb_image(t, segmented_rgb(classes, names).reshape(h, w, 3))
