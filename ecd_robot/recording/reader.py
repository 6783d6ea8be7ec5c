"""Reading recorded episodes back: time-aligned arrays per channel, images decoded on demand.

`load_episode(path)` reads the whole file record by record with CRC validation. A truncated or
corrupt file gives what was readable up to the damage, with `Episode.problems` saying what was
not; a file of another format version is refused, naming both versions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ecd_robot.errors import EcdError
from ecd_robot.recording import topics as T


class RecordingError(EcdError):
    """A recording that cannot be read at all (not MCAP, another format version)."""


@dataclass
class TopicData:
    """One topic's messages in time order: `times` in seconds from the episode's start."""

    times: np.ndarray
    messages: list[Any]  # decoded: dicts (JSON) or protobuf objects


@dataclass
class Episode:
    path: Path
    metadata: dict[str, dict[str, str]]
    topics: dict[str, TopicData]
    start_ns: int
    problems: list[str] = field(default_factory=list)

    # -- convenience views -------------------------------------------------------------------
    def _topic(self, topic: str) -> TopicData:
        return self.topics.get(topic, TopicData(np.zeros(0), []))

    def joint_positions(self) -> tuple[np.ndarray, np.ndarray]:
        data = self._topic(T.JOINT_STATES)
        q = [[j.position for j in m.joints] for m in data.messages]
        return data.times, np.array(q).reshape(-1, 6)

    def joint_commands(self) -> tuple[np.ndarray, np.ndarray]:
        data = self._topic(T.JOINT_COMMAND)
        return data.times, np.array([m["q"] for m in data.messages]).reshape(-1, 6)

    def observations(self) -> tuple[np.ndarray, np.ndarray]:
        """(times, observations (N, 12) or (N, 39) as the policy's layout was)."""
        data = self._topic(T.OBSERVATION)
        obs = [m["obs"] for m in data.messages]
        return data.times, np.array(obs).reshape(len(obs), -1) if obs else np.zeros((0, 12))

    def env_steps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Meta-World rollouts: (times, reward, success) per step."""
        data = self._topic(T.ENV_STEP)
        reward = np.array([m["reward"] for m in data.messages], float)
        return data.times, reward, np.array([m["success"] for m in data.messages], bool)

    def actions(self) -> tuple[np.ndarray, np.ndarray]:
        data = self._topic(T.ACTION)
        return data.times, np.array([m["action"] for m in data.messages]).reshape(-1, 4)

    def events(self) -> list[dict[str, Any]]:
        data = self._topic(T.SAFETY_EVENTS)
        return [{"time": float(t), **m} for t, m in zip(data.times, data.messages, strict=True)]

    @property
    def image_count(self) -> int:
        return len(self._topic(T.IMAGE).messages)

    def image(self, index: int) -> np.ndarray:
        """The index-th camera frame as RGB (decoded now, not at load)."""
        message = self._topic(T.IMAGE).messages[index]
        bgr = cv2.imdecode(np.frombuffer(message.data, np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    @property
    def outcome(self) -> dict[str, Any]:
        return {k: _parse(v) for k, v in self.metadata.get(T.OUTCOME_METADATA, {}).items()}

    @property
    def episode_info(self) -> dict[str, Any]:
        return {k: _parse(v) for k, v in self.metadata.get(T.EPISODE_METADATA, {}).items()}


def _parse(text: str) -> Any:
    try:
        return json.loads(text)
    except (json.JSONDecodeError, TypeError):
        return text


def load_episode(path: Path | str) -> Episode:
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"no recording at {path}")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: dict[str, dict[str, str]] = {}
    raw: dict[str, list[tuple[int, bytes]]] = {}
    problems: list[str] = []
    count = 0
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic = channels[record.channel_id].topic
                    raw.setdefault(topic, []).append((record.log_time, record.data))
                    count += 1
        # Damaged bytes fail in whichever library meets them first (mcap's records, struct
        # unpacking of a cut header, the zstd or lz4 chunk decoder): all mean "read no further".
        except Exception as exc:
            if not schemas and not channels and count == 0:
                raise RecordingError(
                    f"{path} is not a readable MCAP file ({type(exc).__name__}: {exc})"
                ) from exc
            problems.append(f"read {count} messages, then stopped: {type(exc).__name__}: {exc}")
    _check_version(path, metadata, problems)
    if T.OUTCOME_METADATA not in metadata:
        problems.append("no outcome: the episode's recording was not closed (interrupted?)")
    start = min((t for messages in raw.values() for t, _ in messages), default=0)
    topics = {topic: _decode(topic, messages, start, problems) for topic, messages in raw.items()}
    return Episode(path, metadata, topics, start, problems)


def _check_version(path: Path, metadata: dict[str, dict[str, str]], problems: list[str]) -> None:
    version = metadata.get(T.VERSION_METADATA)
    if version is None:
        problems.append("no format metadata: not written by ecd, or cut before it")
        return
    ours, theirs = T.FORMAT_VERSION.split(".")[0], version.get("version", "?").split(".")[0]
    if version.get("format") != T.FORMAT_NAME or ours != theirs:
        raise RecordingError(
            f"{path} is format {version.get('format')} {version.get('version')}; this ecd reads "
            f"{T.FORMAT_NAME} {T.FORMAT_VERSION} (open it with the ecd version that wrote it)"
        )


def _decode(topic: str, messages: list[tuple[int, bytes]], start: int, problems) -> TopicData:
    messages.sort(key=lambda item: item[0])
    times = np.array([(t - start) * 1e-9 for t, _ in messages])
    message_class = T.PROTOBUF_TOPICS.get(topic)
    decoded = []
    for _, data in messages:
        try:
            decoded.append(message_class.FromString(data) if message_class else json.loads(data))
        except Exception as exc:  # one bad message must not hide the rest
            problems.append(f"{topic}: a message could not be decoded ({exc})")
            decoded.append(None)
    keep = [i for i, m in enumerate(decoded) if m is not None]
    return TopicData(times[keep], [decoded[i] for i in keep])
