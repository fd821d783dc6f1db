"""Our records and estimates as Foxglove's well-known messages (tools.foxglove.schemas):
plain functions of numbers to JSON-ready dicts, shared by `export --mcap` and
`bridge foxglove`.

Frames (`frame_id`): `field` (the field or map frame: origin at the field's
centre or the map's origin, x along the long axis, z up), `robot` (the
estimate: x ahead, y left), `truth` (the ground-truth pose, when a log has
one), `camera` (the camera's optical frame: z along the lens axis, x right, y
down, as images are drawn) and `laser` (the scanner, as mounted).
"""

import base64
import math

import numpy as np

from onboard.logs.records import CONTROL, DISTURBANCE, ERROR, GAP, INVALID

SCENE_HEIGHT = 0.05  # m: rays and labels are drawn this far above the carpet
MAP_WALL_HEIGHT = 0.3  # m: an occupied map cell's cuboid
COLOURS = {  # as the browser viewer draws them (r, g, b, a: 0..1)
    "particle": (0.23, 0.44, 0.85, 1.0), "estimate": (0.85, 0.25, 0.18, 1.0), "truth": (0.11, 0.60, 0.23, 1.0),
    "ray": (0.89, 0.64, 0.10, 1.0), "ray_bearing_only": (0.89, 0.64, 0.10, 0.4), "beacon": (0.69, 0.24, 0.78, 1.0),
    "goal": (0.82, 0.69, 0.0, 1.0), "goal-blue": (0.13, 0.38, 0.82, 1.0), "marker": (0.82, 0.31, 0.13, 1.0),
    "carpet": (0.87, 0.93, 0.87, 1.0), "line": (1.0, 1.0, 1.0, 1.0), "wall": (0.25, 0.25, 0.25, 1.0),
    "label": (0.1, 0.1, 0.1, 1.0),
}
# the optical frame's axes in the camera's body-like frame (x along the lens, y left, z up): columns x, y, z
OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def nanoseconds(t):
    """A time in s as integer ns, as MCAP and Foxglove's protocol stamp messages (before 0: 0)."""
    return max(int(round(float(t) * 1e9)), 0)


def stamp(t):
    """A time in s as Foxglove's {sec, nsec} (times before 0 as 0)."""
    ns = nanoseconds(t)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def colour(name):
    r, g, b, a = COLOURS[name]
    return {"r": r, "g": g, "b": b, "a": a}


def vector(x=0.0, y=0.0, z=0.0):
    return {"x": float(x), "y": float(y), "z": float(z)}


def yaw_quaternion(theta):
    """The rotation by `theta` (rad, CCW) about z."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


def matrix_quaternion(r):
    """The unit quaternion of a 3x3 rotation matrix (Shepperd's method: the largest
    of w, x, y, z first, for precision)."""
    r = np.asarray(r, float)
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    k = int(np.argmax([trace, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    w, x, y, z = q
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def pose(x, y, theta, z=0.0):
    return {"position": vector(x, y, z), "orientation": yaw_quaternion(float(theta))}


def pose_in_frame(t, x, y, theta, frame_id="field"):
    """foxglove.PoseInFrame: a planar pose (m, m, rad) in `frame_id`."""
    return {"timestamp": stamp(t), "frame_id": frame_id, "pose": pose(x, y, theta)}


def poses_in_frame(t, xs, ys, thetas, frame_id="field"):
    """foxglove.PosesInFrame: particles (lists of m, m, rad)."""
    return {"timestamp": stamp(t), "frame_id": frame_id,
            "poses": [pose(x, y, th) for x, y, th in zip(xs, ys, thetas)]}


def transform(t, parent, child, translation, rotation):
    return {"timestamp": stamp(t), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vector(*translation), "rotation": rotation}


def planar_transform(t, parent, child, x, y, theta):
    """foxglove.FrameTransform of a planar pose (m, m, rad) of `child` in `parent`."""
    return transform(t, parent, child, (x, y, 0.0), yaw_quaternion(float(theta)))


def camera_transform(t, camera_model, pan, tilt):
    """foxglove.FrameTransform robot -> camera (optical frame) for the head's pan and
    tilt (rad), from the robot's camera model (onboard.vision.camera)."""
    from onboard.vision.camera import camera_position, head_rotation

    rotation = head_rotation(pan, tilt) @ OPTICAL
    return transform(t, "robot", "camera", camera_position(camera_model, pan, tilt), matrix_quaternion(rotation))


def frame_transforms(transforms):
    return {"transforms": list(transforms)}


def laser_scan(t, rec, frame_id="laser"):
    """foxglove.LaserScan of a `scan` record (docs/log-format.md): ranges in m, 0 where
    nothing returned; intensities the reflector flags (1: a retro-reflective return)."""
    ranges = [float(r) if math.isfinite(r) else 0.0 for r in rec["ranges"]]
    n = len(ranges)
    start, step = float(rec["angle_min"]), float(rec["angle_increment"])
    reflector = rec.get("reflector")
    intensities = [float(v) for v in reflector] if isinstance(reflector, list) and len(reflector) == n else []
    return {"timestamp": stamp(t), "frame_id": frame_id, "pose": pose(0.0, 0.0, 0.0), "start_angle": start,
            "end_angle": start + step * max(n - 1, 0), "ranges": ranges, "intensities": intensities}


def raw_image(t, rec, frame_id="camera"):
    """foxglove.RawImage (rgb8) of a `frame` record's YCbCr pixels."""
    from tools.frames import ycbcr_to_rgb

    w, h = int(rec["width"]), int(rec["height"])
    return rgb_image(t, ycbcr_to_rgb(np.frombuffer(rec["data"], np.uint8).reshape(h, w, 3)), frame_id)


def rgb_image(t, rgb, frame_id="camera"):
    """foxglove.RawImage (rgb8) of an (H, W, 3) array of 0..255."""
    h, w = rgb.shape[:2]
    return {"timestamp": stamp(t), "frame_id": frame_id, "width": int(w), "height": int(h), "encoding": "rgb8",
            "step": 3 * int(w), "data": base64.b64encode(np.ascontiguousarray(rgb, np.uint8).tobytes()).decode("ascii")}


LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


def log_entry(t, level, message, name):
    """foxglove.Log: `level` one of LOG_LEVELS' names."""
    return {"timestamp": stamp(t), "level": LOG_LEVELS[level], "message": str(message), "name": str(name),
            "file": "", "line": 0}


def record_log(t, rec):
    """foxglove.Log of a record worth a line in Foxglove's log panel (an error, a
    disturbance, a recording gap, an invalid record, a control request), or None. (A
    safety-state change is in `stats`: `safety_log`.)"""
    kind, get = rec.get("type"), rec.get
    line = {ERROR: ("error", f"{get('stage')}: {get('error')}", "runtime"),
            DISTURBANCE: ("warning", f"disturbance: {get('kind')}", "simulator"),
            GAP: ("warning", f"recording gap: {get('dropped')} records dropped ({get('reason')})", "recorder"),
            INVALID: ("warning", f"invalid record: {get('reason')}", "recorder"),
            CONTROL: ("info", f"control: {get('cmd')}", "control")}.get(kind)
    return log_entry(t, *line) if line else None


def safety_log(t, before, now):
    """foxglove.Log of a change of the loop's `safety_state` (stats; the index in
    onboard.runtime.safety.STATES) from `before` to `now`, or None when it did not change."""
    from onboard.runtime.safety import STATES

    if not (isinstance(now, int) and not isinstance(now, bool) and 0 <= now < len(STATES)) or now == before:
        return None
    return log_entry(t, "warning" if now else "info", f"safety: {STATES[now]}", "safety")


# -- the scene: the world once, the observations per frame ----------------------------------
def entity(t, id_, frame_id, **primitives):
    return {"timestamp": stamp(t), "frame_id": frame_id, "id": id_, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": frame_id != "field", "metadata": [], **primitives}


def label(x, y, z, text, size=12.0):
    return {"pose": pose(x, y, 0.0, z), "billboard": True, "font_size": size, "scale_invariant": True,
            "color": colour("label"), "text": str(text)}


def landmark_colour(lm):
    """A goal's colour from its id (goal-blue, goal-yellow) when it names one, else its kind's."""
    if lm["kind"] == "goal":
        return colour("goal-blue") if "blue" in str(lm["id"]) else colour("goal")
    return colour(lm["kind"]) if lm["kind"] in COLOURS else colour("wall")


def field_scene(t, world):
    """foxglove.SceneUpdate of a field (tools.viewer.timeline.world_of_field): the
    carpet, the field's outline, each landmark as a post with its id as a label."""
    x0, x1, y0, y1 = world["carpet"]
    half_l, half_w = world["length"] / 2.0, world["width"] / 2.0
    outline = [vector(-half_l, -half_w, 0.002), vector(half_l, -half_w, 0.002), vector(half_l, half_w, 0.002),
               vector(-half_l, half_w, 0.002)]
    posts, texts = [], []
    for lm in world["landmarks"]:
        height = 0.4 if lm["kind"] == "beacon" else 0.3
        size = 0.2 if lm["kind"] == "goal" else 0.1
        posts.append({"pose": pose(lm["x"], lm["y"], 0.0, height / 2.0), "size": vector(size, size, height),
                      "bottom_scale": 1.0, "top_scale": 1.0, "color": landmark_colour(lm)})
        texts.append(label(lm["x"], lm["y"], height + 0.1, lm["id"]))
    carpet = {"pose": pose((x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.0, -0.005), "size": vector(x1 - x0, y1 - y0, 0.01),
              "color": colour("carpet")}
    line = {"type": 1, "pose": pose(0.0, 0.0, 0.0), "thickness": 0.05, "scale_invariant": False, "points": outline,
            "color": colour("line"), "colors": [], "indices": []}
    return {"deletions": [], "entities": [entity(t, "world", "field", cubes=[carpet], lines=[line],
                                                 cylinders=posts, texts=texts)]}


def map_scene(t, world):
    """foxglove.SceneUpdate of an occupancy map (tools.viewer.timeline.world_of_map):
    its obstacle cells as cuboids, one per run of occupied cells along a row, and
    the reflective markers as posts."""
    w, h, res = world["width"], world["height"], world["resolution"]
    ox, oy = world["origin"]
    occupied = np.frombuffer(base64.b64decode(world["cells"]), np.uint8).reshape(h, w) == 1
    padded = np.zeros((h, w + 2), bool)
    padded[:, 1:-1] = occupied
    edges = np.diff(padded.astype(np.int8), axis=1)  # +1 where a run starts, -1 one past where it ends
    rows, starts = np.nonzero(edges == 1)
    _, ends = np.nonzero(edges == -1)  # row-major order: the k-th end closes the k-th start
    cubes = [{"pose": pose(ox + (s + e) * res / 2.0, oy + (r + 0.5) * res, 0.0, MAP_WALL_HEIGHT / 2.0),
              "size": vector((e - s) * res, res, MAP_WALL_HEIGHT), "color": colour("wall")}
             for r, s, e in zip(rows.tolist(), starts.tolist(), ends.tolist())]
    posts = [{"pose": pose(mx, my, 0.0, 0.25), "size": vector(0.08, 0.08, 0.5), "bottom_scale": 1.0, "top_scale": 1.0,
              "color": colour("marker")} for mx, my in world["markers"]]
    texts = [label(mx, my, 0.6, f"marker {i}") for i, (mx, my) in enumerate(world["markers"])]
    return {"deletions": [], "entities": [entity(t, "world", "field", cubes=cubes, cylinders=posts, texts=texts)]}


def world_scene(t, world):
    return field_scene(t, world) if world["kind"] == "field" else map_scene(t, world)


def observation_scene(t, observations, unknown_length=1.0):
    """foxglove.SceneUpdate of one frame's observations as rays in the `robot` frame:
    to the raw distance when there is one, `unknown_length` m (fainter) when the
    observation has a bearing only; each labelled with its landmark."""
    known, bearing_only, texts = [], [], []
    for o in observations:
        b = o.get("bearing")
        if b is None or not math.isfinite(b):
            continue
        d = o.get("distance")
        ranged = d is not None and math.isfinite(d)
        length = d if ranged else unknown_length
        end = vector(length * math.cos(b), length * math.sin(b), SCENE_HEIGHT)
        (known if ranged else bearing_only).extend([vector(0.0, 0.0, SCENE_HEIGHT), end])
        texts.append(label(end["x"], end["y"], SCENE_HEIGHT + 0.05, o.get("landmark"), size=10.0))
    lines = [{"type": 2, "pose": pose(0.0, 0.0, 0.0), "thickness": 2.0, "scale_invariant": True, "points": points,
              "color": colour(name), "colors": [], "indices": []}
             for points, name in ((known, "ray"), (bearing_only, "ray_bearing_only")) if points]
    return {"deletions": [], "entities": [entity(t, "observations", "robot", lines=lines, texts=texts)]}
