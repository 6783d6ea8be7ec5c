"""The recording format: topics, frames, schemas and its version.

One schema per topic. Foxglove's protobuf schemas where one exists, so Foxglove's 3D, Image and
Plot panels and Rerun's MCAP importer understand the files as they are; JSON schemas (named
`ecd.*`) for the rest. Bump `FORMAT_VERSION` when a topic's meaning or layout changes: the
reader refuses files of another major version and says which.
"""

from __future__ import annotations

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

FORMAT_NAME = "ecd-rollout"
FORMAT_VERSION = "1.0"
VERSION_METADATA = "ecd.format"
OUTCOME_METADATA = "ecd.outcome"
EPISODE_METADATA = "ecd.episode"
CALIBRATION_METADATA = "ecd.calibration"

WORLD_FRAME, BASE_FRAME = "world", "base"
TCP_FRAME, GOAL_FRAME, CAMERA_FRAME = "tcp", "tcp_goal", "camera"

# Protobuf (Foxglove) topics.
TF = "/tf"  # world->base, base->tcp (measured), base->tcp_goal, base->camera, base->marker_<id>
TCP_POSE = "/robot/tcp"  # measured TCP, policy rate
JOINT_STATES = "/robot/joint_states"  # measured joints, every servo cycle (500 Hz)
IMAGE = "/camera/image"  # JPEG, every frame the loop used
CALIBRATION = "/camera/calibration"  # with every image, as Foxglove's Image panel expects

PROTOBUF_TOPICS = {
    TF: FrameTransforms,
    TCP_POSE: PoseInFrame,
    JOINT_STATES: JointStates,
    IMAGE: CompressedImage,
    CALIBRATION: CameraCalibration,
}

# JSON topics.
JOINT_COMMAND = "/robot/joint_command"
OBSERVATION = "/policy/observation"
ACTION = "/policy/action"
DETECTIONS = "/perception/detections"
SAFETY_EVENTS = "/safety/events"
TIMING = "/loop/timing"
ENV_STEP = "/env/step"  # Meta-World rollouts: reward and success per step
STEP = "(policy step)"  # internal: one queue item that fans out to the step topics below


def _numbers(n: int | None = None) -> dict:
    schema = {"type": "array", "items": {"type": "number"}}
    return {**schema, "minItems": n, "maxItems": n} if n else schema


JSON_TOPICS: dict[str, tuple[str, dict]] = {
    JOINT_COMMAND: ("ecd.JointCommand", {
        "type": "object", "properties": {"q": _numbers(6)}, "required": ["q"],
    }),
    OBSERVATION: ("ecd.Observation", {
        "type": "object",
        "properties": {"obs": _numbers(), "task": {"type": "string"},  # 12 (cw12) or 39
                       "status": {"enum": ["ok", "hold"]},
                       "missing": {"type": "array", "items": {"type": "string"}}},
        "required": ["obs", "task", "status"],
    }),
    ACTION: ("ecd.Action", {
        "type": "object",
        "properties": {"action": _numbers(4), "gripper_closed": {"type": "boolean"},
                       "goal": _numbers(3)},
        "required": ["action", "gripper_closed"],
    }),
    DETECTIONS: ("ecd.Detections", {
        "type": "object",
        "properties": {"markers": {"type": "array", "items": {
            "type": "object",
            "properties": {"id": {"type": "integer"}, "position": _numbers(3),
                           "normal": _numbers(3), "reprojection_px": {"type": "number"}},
        }}},
    }),
    SAFETY_EVENTS: ("ecd.SafetyEvent", {
        "type": "object",
        "properties": {"rule": {"type": "string"}, "action": {"type": "string"},
                       "detail": {"type": "string"}},
        "required": ["rule", "action", "detail"],
    }),
    ENV_STEP: ("ecd.EnvStep", {
        "type": "object",
        "properties": {"reward": {"type": "number"}, "success": {"type": "boolean"}},
    }),
    TIMING: ("ecd.LoopTiming", {
        "type": "object",
        "properties": {"perception_ms": {"type": "number"}, "policy_ms": {"type": "number"},
                       "control_ms": {"type": "number"}},
    }),
}  # fmt: skip

# Which field of a policy-step record goes to which JSON topic as it is (the step's
# "detections", marker poses, go to /tf and, as positions and normals, to DETECTIONS).
STEP_JSON_FIELDS = {
    OBSERVATION: "observation", ACTION: "action", TIMING: "timing", ENV_STEP: "env",
}  # fmt: skip


def version_metadata() -> dict[str, str]:
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION}
