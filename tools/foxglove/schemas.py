"""Foxglove's well-known message schemas, as JSON Schema (schema encoding
`jsonschema`, message encoding `json`): the types `export --mcap` and `bridge
foxglove` write, so that Foxglove draws them in its 3D, image, plot and log
panels.

Field names and types follow Foxglove's schema reference (the `foxglove-sdk`
package's message classes carry the same fields; tests/test_foxglove.py checks
every property here against them when the SDK is installed). In JSON, a
`time` or `duration` is `{"sec", "nsec"}`, an enum its integer value, and
`bytes` a base64 string.
"""

NUMBER = {"type": "number"}
INTEGER = {"type": "integer"}
STRING = {"type": "string"}
BOOLEAN = {"type": "boolean"}
BYTES = {"type": "string", "contentEncoding": "base64"}


def obj(title, description, **properties):
    return {"title": title, "description": description, "type": "object", "properties": properties}


def array(items):
    return {"type": "array", "items": items}


def enum(title, description, **values):
    return {"title": title, "description": description,
            "oneOf": [{"title": name, "const": value} for name, value in values.items()]}


TIME = obj("time", "Timestamp (s and ns since an epoch)",
           sec={"type": "integer", "minimum": 0}, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
DURATION = obj("duration", "Duration (s and ns)", sec=INTEGER, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
VECTOR2 = obj("foxglove.Vector2", "A vector in 2D space", x=NUMBER, y=NUMBER)
VECTOR3 = obj("foxglove.Vector3", "A vector in 3D space", x=NUMBER, y=NUMBER, z=NUMBER)
POINT3 = obj("foxglove.Point3", "A point in 3D space", x=NUMBER, y=NUMBER, z=NUMBER)
QUATERNION = obj("foxglove.Quaternion", "A quaternion (x, y, z, w)", x=NUMBER, y=NUMBER, z=NUMBER, w=NUMBER)
POSE = obj("foxglove.Pose", "A position and orientation", position=VECTOR3, orientation=QUATERNION)
COLOR = obj("foxglove.Color", "A colour in RGBA, each 0..1", r=NUMBER, g=NUMBER, b=NUMBER, a=NUMBER)
KEY_VALUE = obj("foxglove.KeyValuePair", "A key with its value", key=STRING, value=STRING)

ARROW = obj("foxglove.ArrowPrimitive", "An arrow", pose=POSE, shaft_length=NUMBER, shaft_diameter=NUMBER,
            head_length=NUMBER, head_diameter=NUMBER, color=COLOR)
CUBE = obj("foxglove.CubePrimitive", "A cuboid", pose=POSE, size=VECTOR3, color=COLOR)
SPHERE = obj("foxglove.SpherePrimitive", "A sphere or ellipsoid", pose=POSE, size=VECTOR3, color=COLOR)
CYLINDER = obj("foxglove.CylinderPrimitive", "A cylinder, cone or truncated cone", pose=POSE, size=VECTOR3,
               bottom_scale=NUMBER, top_scale=NUMBER, color=COLOR)
LINE_TYPE = enum("foxglove.LineType", "How the points make lines", LINE_STRIP=0, LINE_LOOP=1, LINE_LIST=2)
LINE = obj("foxglove.LinePrimitive", "Points connected by lines", type=LINE_TYPE, pose=POSE, thickness=NUMBER,
           scale_invariant=BOOLEAN, points=array(POINT3), color=COLOR, colors=array(COLOR), indices=array(INTEGER))
TRIANGLES = obj("foxglove.TriangleListPrimitive", "A set of triangles", pose=POSE, points=array(POINT3), color=COLOR,
                colors=array(COLOR), indices=array(INTEGER))
TEXT = obj("foxglove.TextPrimitive", "A text label", pose=POSE, billboard=BOOLEAN, font_size=NUMBER,
           scale_invariant=BOOLEAN, color=COLOR, text=STRING)
MODEL = obj("foxglove.ModelPrimitive", "A 3D model", pose=POSE, scale=VECTOR3, color=COLOR, override_color=BOOLEAN,
            url=STRING, media_type=STRING, data=BYTES)
SCENE_ENTITY = obj("foxglove.SceneEntity", "A visual element in a 3D scene", timestamp=TIME, frame_id=STRING,
                   id=STRING, lifetime=DURATION, frame_locked=BOOLEAN, metadata=array(KEY_VALUE), arrows=array(ARROW),
                   cubes=array(CUBE), spheres=array(SPHERE), cylinders=array(CYLINDER), lines=array(LINE),
                   triangles=array(TRIANGLES), texts=array(TEXT), models=array(MODEL))
DELETION_TYPE = enum("foxglove.SceneEntityDeletionType", "Which entities a deletion matches", MATCHING_ID=0, ALL=1)
SCENE_DELETION = obj("foxglove.SceneEntityDeletion", "Deletes entities of a scene", timestamp=TIME,
                     type=DELETION_TYPE, id=STRING)
LOG_LEVEL = enum("foxglove.LogLevel", "Log level", UNKNOWN=0, DEBUG=1, INFO=2, WARNING=3, ERROR=4, FATAL=5)

SCHEMAS = {
    "foxglove.PoseInFrame": obj("foxglove.PoseInFrame", "A timestamped pose in a named frame", timestamp=TIME,
                                frame_id=STRING, pose=POSE),
    "foxglove.PosesInFrame": obj("foxglove.PosesInFrame", "An array of timestamped poses in a named frame",
                                 timestamp=TIME, frame_id=STRING, poses=array(POSE)),
    "foxglove.LaserScan": obj("foxglove.LaserScan", "A single scan from a planar laser range-finder", timestamp=TIME,
                              frame_id=STRING, pose=POSE, start_angle=NUMBER, end_angle=NUMBER, ranges=array(NUMBER),
                              intensities=array(NUMBER)),
    "foxglove.RawImage": obj("foxglove.RawImage", "A raw image", timestamp=TIME, frame_id=STRING, width=INTEGER,
                             height=INTEGER, encoding=STRING, step=INTEGER, data=BYTES),
    "foxglove.SceneUpdate": obj("foxglove.SceneUpdate", "An update to the entities of a 3D scene",
                                deletions=array(SCENE_DELETION), entities=array(SCENE_ENTITY)),
    "foxglove.FrameTransform": obj("foxglove.FrameTransform", "A transform between two reference frames",
                                   timestamp=TIME, parent_frame_id=STRING, child_frame_id=STRING,
                                   translation=VECTOR3, rotation=QUATERNION),
    "foxglove.Log": obj("foxglove.Log", "A log message", timestamp=TIME, level=LOG_LEVEL, message=STRING, name=STRING,
                        file=STRING, line={"type": "integer", "minimum": 0}),
}
SCHEMAS["foxglove.FrameTransforms"] = obj("foxglove.FrameTransforms", "An array of FrameTransform messages",
                                          transforms=array(SCHEMAS["foxglove.FrameTransform"]))


def channel_schema(topic, schema_name, own_schemas):
    """(schema name, JSON Schema) of a channel: Foxglove's `schema_name`, or, for None,
    our own record's under `legged_mcl.<topic with dots>` from `own_schemas[topic]`."""
    if schema_name is not None:
        return schema_name, SCHEMAS[schema_name]
    return "legged_mcl." + topic.strip("/").replace("/", "."), own_schemas[topic]
