"""The MCAP log format (docs/log-format.md): topics, schemas and message builders.

Each grasp step writes, all at the step's log time: ``/camera/depth``, ``/grasp/annotation``,
``/policy/position_probability`` and ``/policy/angle`` (when the planner has maps) and ``/grasp``.
Each episode writes ``/camera/calibration`` at its first step and ``/episode`` after its last, so a reader
knows an episode is complete once its ``/episode`` message has arrived.
"""

from __future__ import annotations

import json

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CircleAnnotation_pb2 import CircleAnnotation
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.timestamp_pb2 import Timestamp

from hybridgrasp.sim.camera import Camera
from hybridgrasp.sim.grasp import Grasp
from hybridgrasp.sim.jaws import jaw_segments

FORMAT_VERSION = "1"
PROFILE = "hybridgrasp"
METADATA_NAME = "hybridgrasp"
FRAME_ID = "camera"

DEPTH = "/camera/depth"
CALIBRATION = "/camera/calibration"
ANNOTATION = "/grasp/annotation"
POSITION_PROBABILITY = "/policy/position_probability"
ANGLE = "/policy/angle"
GRASP = "/grasp"
EPISODE = "/episode"

PROTOBUF_TOPICS = {DEPTH: RawImage, CALIBRATION: CameraCalibration, ANNOTATION: ImageAnnotations,
                   POSITION_PROBABILITY: RawImage, ANGLE: RawImage}

GRASP_SCHEMA = {
    "title": "hybridgrasp.Grasp",
    "description": "One planned and executed grasp g = (u, v, phi) and its outcome.",
    "type": "object",
    "properties": {
        "episode": {"type": "integer"}, "step": {"type": "integer"},
        "u": {"type": "integer", "description": "pixel column, +u along world +x"},
        "v": {"type": "integer", "description": "pixel row, +v along world -y"},
        "index": {"type": "integer", "description": "row-major pixel index v * width + u"},
        "angle": {"type": "number", "description": "jaw line angle phi in [-pi/2, pi/2], from +u towards +v"},
        "x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"},
        "yaw": {"type": "number", "description": "gripper yaw about world +z (= -phi)"},
        "source": {"type": "string", "enum": ["policy", "exploration"]},
        "reward": {"type": "number"}, "success": {"type": "boolean"},
        "failure": {"type": ["string", "null"], "enum": ["missed", "slipped", "collided", "unreachable", None]},
        "object": {"type": ["string", "null"], "description": "object lifted or touched"},
        "objects": {"type": "array", "items": {"type": "string"}, "description": "objects in the bin"},
        "sim_time": {"type": "number", "description": "episode clock after the grasp, seconds"},
        "tried": {"type": "array", "description": "grasps a look-ahead planner probed on this image before it "
                  "chose, in order (the chosen one among them)",
                  "items": {"type": "object", "properties": {"u": {"type": "integer"}, "v": {"type": "integer"},
                                                             "angle": {"type": "number"},
                                                             "success": {"type": "boolean"}},
                            "required": ["u", "v", "angle", "success"]}},
    },
    "required": ["episode", "step", "u", "v", "index", "angle", "source", "reward", "success"],
}

EPISODE_SCHEMA = {
    "title": "hybridgrasp.Episode",
    "description": "One finished episode; written after its last step.",
    "type": "object",
    "properties": {
        "episode": {"type": "integer"}, "seed": {"type": "integer"},
        "object_set": {"type": "string"}, "objects": {"type": "array", "items": {"type": "string"}},
        "planner": {"type": "string"}, "checkpoint": {"type": ["string", "null"]},
        "steps": {"type": "integer"}, "successes": {"type": "integer"},
        "iteration": {"type": ["integer", "null"]},
        "env": {"type": "object", "description": "the resolved simulator config"},
        "cleared": {"type": "array", "items": {"type": "string"}, "description": "a pile or packed round's objects "
                    "taken by successful grasps"},
        "lost": {"type": "array", "items": {"type": "string"}, "description": "objects that left the bin (taken "
                 "out, not cleared)"},
        "outside": {"type": "array", "items": {"type": "string"}, "description": "objects that came to rest in the "
                    "bin outside the grasp area (left in play)"},
        "left_out": {"type": "array", "items": {"type": "string"}, "description": "packed objects with no room"},
    },
    "required": ["episode", "seed", "object_set", "objects", "planner", "steps", "successes", "env"],
}

JSON_TOPICS = {GRASP: GRASP_SCHEMA, EPISODE: EPISODE_SCHEMA}

OK_COLOR = Color(r=0.1, g=0.9, b=0.2, a=1.0)
FAIL_COLOR = Color(r=1.0, g=0.2, b=0.1, a=1.0)


def timestamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def raw_image(image: np.ndarray, ns: int) -> RawImage:
    """A float32 H x W map as ``foxglove.RawImage`` with encoding 32FC1 (little-endian)."""
    data = np.ascontiguousarray(image, dtype="<f4")
    h, w = data.shape
    return RawImage(timestamp=timestamp(ns), frame_id=FRAME_ID, width=w, height=h, encoding="32FC1",
                    step=4 * w, data=data.tobytes())


def calibration(camera: Camera, ns: int) -> CameraCalibration:
    k = camera.intrinsics
    return CameraCalibration(
        timestamp=timestamp(ns), frame_id=FRAME_ID, width=k.width, height=k.height, distortion_model="plumb_bob",
        D=[0.0] * 5, K=[k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        P=[k.fx, 0.0, k.cx, 0.0, 0.0, k.fy, k.cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def annotation(grasp: Grasp, half_open_px: float, pad_px: float, success: bool, ns: int) -> ImageAnnotations:
    """The planned grasp over the depth image: the two jaws, the closing line between them, the centre.

    Foxglove puts (0, 0) at the top-left corner of the top-left pixel, so pixel centres sit at +0.5.
    """
    color, t = (OK_COLOR if success else FAIL_COLOR), timestamp(ns)
    jaws = [Point2(x=u + 0.5, y=v + 0.5) for u, v in jaw_segments(grasp, half_open_px, pad_px)]
    mid = [Point2(x=(jaws[0].x + jaws[1].x) / 2, y=(jaws[0].y + jaws[1].y) / 2),
           Point2(x=(jaws[2].x + jaws[3].x) / 2, y=(jaws[2].y + jaws[3].y) / 2)]
    return ImageAnnotations(
        points=[PointsAnnotation(timestamp=t, type=PointsAnnotation.LINE_LIST, points=jaws, outline_color=color,
                                 thickness=2.0),
                PointsAnnotation(timestamp=t, type=PointsAnnotation.LINE_LIST, points=mid, outline_color=color,
                                 thickness=1.0)],
        circles=[CircleAnnotation(timestamp=t, position=Point2(x=grasp.u + 0.5, y=grasp.v + 0.5), diameter=3.0,
                                  thickness=1.0, outline_color=color, fill_color=color)])


def json_bytes(payload: dict) -> bytes:
    return json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
