"""Episode recording to MCAP, off the control loop.

The loop calls `EpisodeRecorder.joint_state`, `.step`, `.event`, ...: each only puts a small
tuple on a bounded queue (`put_nowait`; a full queue drops the message and counts it). A
background thread turns the tuples into messages (JPEG-encodes images, serialises protobuf) and
writes them. `close()` drains the queue, writes the episode's outcome and the drop count as
metadata and finishes the file (summary, index, CRCs).

Topics and schemas are in `recording.topics`: Foxglove's protobuf schemas where one exists
(transforms, TCP pose, compressed images, camera calibration, joint states), JSON schemas for the
rest. Timestamps are UNIX nanoseconds: the episode's wall-clock start plus the robot clock's
time since the episode began (the simulator's time, or the controller's on hardware).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from scipy.spatial.transform import Rotation

from ecd_robot.recording import topics as T
from ecd_robot.robot.ur5e_description import JOINT_NAMES

JOINT_BATCH = 50  # servo cycles per hand-off to the writer thread (0.1 s at 500 Hz)


@dataclass
class RecorderStats:
    written: int = 0
    dropped: int = 0
    dropped_by_topic: dict[str, int] = field(default_factory=dict)


def _timestamp(message_time, ns: int) -> None:
    message_time.FromNanoseconds(ns)


def _pose(message_pose, T_: np.ndarray) -> None:
    message_pose.position.x, message_pose.position.y, message_pose.position.z = map(
        float, T_[:3, 3]
    )
    x, y, z, w = Rotation.from_matrix(T_[:3, :3]).as_quat()
    message_pose.orientation.x, message_pose.orientation.y = float(x), float(y)
    message_pose.orientation.z, message_pose.orientation.w = float(z), float(w)


def _transform(parent: str, child: str, T_: np.ndarray, ns: int) -> FrameTransform:
    message = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    _timestamp(message.timestamp, ns)
    message.translation.x, message.translation.y, message.translation.z = map(float, T_[:3, 3])
    x, y, z, w = Rotation.from_matrix(T_[:3, :3]).as_quat()
    message.rotation.x, message.rotation.y = float(x), float(y)
    message.rotation.z, message.rotation.w = float(z), float(w)
    return message


class EpisodeRecorder:
    """One episode's MCAP file, written by a background thread behind a bounded queue."""

    def __init__(
        self,
        path: Path,
        metadata: dict[str, dict[str, Any]],
        *,
        queue_size: int = 4096,
        jpeg_quality: int = 90,
        attachments: dict[str, tuple[str, bytes]] | None = None,  # name -> (media type, data)
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.stats = RecorderStats()
        self.jpeg_quality = jpeg_quality
        self._start_ns = time.time_ns()
        self._t0: float | None = None
        self._joints: list[tuple] = []
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._file = self.path.open("wb")
        # 256 KiB chunks (about a second of frames and joint states): a file cut short by a
        # crash loses at most its last chunk.
        self._writer = Writer(
            self._file, chunk_size=256 * 1024, compression=CompressionType.ZSTD, enable_crcs=True
        )
        self._writer.start(profile="", library="ecd")
        self._channels: dict[str, int] = {}
        self._register_channels()
        for name, values in {**metadata, T.VERSION_METADATA: T.version_metadata()}.items():
            self._writer.add_metadata(name, {k: _as_text(v) for k, v in values.items()})
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(self._start_ns, self._start_ns, name, media_type, data)
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._closed = False
        self._thread.start()

    # -- what the loop calls (never blocks) ------------------------------------------------------
    def time_ns(self, robot_time: float) -> int:
        """UNIX ns for a robot-clock time (the first one seen is the episode's start)."""
        if self._t0 is None:
            self._t0 = robot_time
        return self._start_ns + round((robot_time - self._t0) * 1e9)

    def joint_state(self, robot_time: float, q, qd, q_cmd) -> None:
        """Measured joints (and the command just sent, if any): every servo cycle. Collected
        here and handed to the writer JOINT_BATCH at a time: one queue hand-off per cycle woke
        the writer thread 500 times a second, and each wake-up cost the loop the GIL."""
        command = None if q_cmd is None else np.array(q_cmd, dtype=float)
        self._joints.append((self.time_ns(robot_time), np.array(q), np.array(qd), command))
        if len(self._joints) >= JOINT_BATCH:
            self._flush_joints()

    def _flush_joints(self) -> None:
        if self._joints:
            batch, self._joints = self._joints, []
            self._put_item((T.JOINT_STATES, batch[0][0], batch), len(batch), T.JOINT_STATES)

    def camera(self, robot_time: float, rgb: np.ndarray, camera_model) -> None:
        self._put(T.IMAGE, robot_time, (rgb, camera_model))

    def step(self, robot_time: float, record: dict[str, Any]) -> None:
        """One policy step: observation, action, detections, TCP poses, timing (a dict)."""
        self._put(T.STEP, robot_time, record)

    def event(self, robot_time: float, rule: str, action: str, detail: str) -> None:
        self._put(T.SAFETY_EVENTS, robot_time, {"rule": rule, "action": action, "detail": detail})

    def _put(self, topic: str, robot_time: float, payload: Any) -> None:
        self._put_item((topic, self.time_ns(robot_time), payload), 1, topic)

    def _put_item(self, item: tuple, messages: int, topic: str) -> None:
        if self._closed:
            raise RuntimeError(f"recording {self.path} is closed")
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.stats.dropped += messages
            self.stats.dropped_by_topic[topic] = (
                self.stats.dropped_by_topic.get(topic, 0) + messages
            )

    # -- the writer thread -----------------------------------------------------------------------
    def _register_channels(self) -> None:
        for topic, message_class in T.PROTOBUF_TOPICS.items():
            schema = register_schema(self._writer, message_class)
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", schema)
        for topic, (schema_name, schema) in T.JSON_TOPICS.items():
            schema_id = self._writer.register_schema(
                schema_name, "jsonschema", json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)

    def _write(self, topic: str, ns: int, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], ns, data, ns)
        self.stats.written += 1

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            topic, ns, payload = item
            if topic == T.JOINT_STATES:
                for sample in payload:
                    self._write_joint_state(*sample)
            elif topic == T.IMAGE:
                self._write_image(ns, *payload)
            elif topic == T.STEP:
                self._write_step(ns, payload)
            else:
                self._write(topic, ns, json.dumps(payload).encode())

    def _write_joint_state(self, ns: int, q, qd, q_cmd) -> None:
        message = JointStates()
        _timestamp(message.timestamp, ns)
        for name, position, velocity in zip(JOINT_NAMES, q, qd, strict=True):
            message.joints.add(name=name, position=float(position), velocity=float(velocity))
        self._write(T.JOINT_STATES, ns, message.SerializeToString())
        if q_cmd is not None:
            self._write(T.JOINT_COMMAND, ns, json.dumps({"q": [float(v) for v in q_cmd]}).encode())

    def _write_image(self, ns: int, rgb: np.ndarray, camera_model) -> None:
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        ok, jpeg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            return
        image = CompressedImage(frame_id=T.CAMERA_FRAME, format="jpeg", data=jpeg.tobytes())
        _timestamp(image.timestamp, ns)
        self._write(T.IMAGE, ns, image.SerializeToString())
        if camera_model is not None:
            calibration = _calibration_message(camera_model, ns)
            self._write(T.CALIBRATION, ns, calibration.SerializeToString())

    def _write_step(self, ns: int, record: dict[str, Any]) -> None:
        """A policy step: transforms and the TCP where the record has a robot (UR5e), then the
        JSON fields it carries (a Meta-World rollout has only observation, action and env)."""
        if record.get("T_base_tcp") is not None:
            self._write_robot_step(ns, record)
        for topic, key in T.STEP_JSON_FIELDS.items():
            if key in record:
                self._write(topic, ns, json.dumps(_jsonable(record[key])).encode())

    def _write_robot_step(self, ns: int, record: dict[str, Any]) -> None:
        transforms = FrameTransforms()
        transforms.transforms.append(_transform(T.WORLD_FRAME, T.BASE_FRAME, np.eye(4), ns))
        for child, key in ((T.TCP_FRAME, "T_base_tcp"), (T.GOAL_FRAME, "T_base_goal"),
                           (T.CAMERA_FRAME, "T_base_cam")):  # fmt: skip
            if record.get(key) is not None:
                pose = np.array(record[key])
                transforms.transforms.append(_transform(T.BASE_FRAME, child, pose, ns))
        markers = []
        for marker in record.get("detections", []):
            pose = np.array(marker["T_base_marker"])
            name = f"marker_{marker['id']}"
            transforms.transforms.append(_transform(T.BASE_FRAME, name, pose, ns))
            markers.append({"id": int(marker["id"]), "position": pose[:3, 3].tolist(),
                            "normal": pose[:3, 2].tolist(),
                            "reprojection_px": float(marker["reprojection_px"])})  # fmt: skip
        self._write(T.TF, ns, transforms.SerializeToString())
        self._write(T.DETECTIONS, ns, json.dumps({"markers": markers}).encode())
        tcp = PoseInFrame(frame_id=T.BASE_FRAME)
        _timestamp(tcp.timestamp, ns)
        _pose(tcp.pose, np.array(record["T_base_tcp"]))
        self._write(T.TCP_POSE, ns, tcp.SerializeToString())

    # -- the end -------------------------------------------------------------------------------
    def close(self, outcome: dict[str, Any] | None = None) -> RecorderStats:
        """Drain the queue, write the outcome and drop counts, finish the file."""
        if self._closed:
            return self.stats
        self._flush_joints()
        self._closed = True
        self._queue.put(None)  # blocks only if full: the loop is over by now
        self._thread.join()
        summary = {**(outcome or {}), "messages_written": self.stats.written,
                   "messages_dropped": self.stats.dropped,
                   "dropped_by_topic": self.stats.dropped_by_topic}  # fmt: skip
        self._writer.add_metadata(T.OUTCOME_METADATA, {k: _as_text(v) for k, v in summary.items()})
        self._writer.finish()
        self._file.close()
        return self.stats


def _calibration_message(camera, ns: int) -> CameraCalibration:
    message = CameraCalibration(
        frame_id=T.CAMERA_FRAME, width=int(camera.width), height=int(camera.height),
        distortion_model="plumb_bob",
    )  # fmt: skip
    _timestamp(message.timestamp, ns)
    K = np.asarray(camera.K, float)
    message.D.extend(float(v) for v in np.asarray(camera.dist, float).ravel())
    message.K.extend(float(v) for v in K.ravel())
    message.R.extend([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    message.P.extend([K[0, 0], 0, K[0, 2], 0, 0, K[1, 1], K[1, 2], 0, 0, 0, 1, 0])
    return message


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.floating | np.integer):
        return value.item()
    return value


def _as_text(value: Any) -> str:
    return value if isinstance(value, str) else json.dumps(_jsonable(value))
