"""The 12-D Meta-World observation from what the robot measures and the camera sees.

Layout (Continual World's cw12): hand (the TCP, or the task's `hand_above_tcp` above it),
object 1, object 2, goal, each xyz in Meta-World coordinates. Objects and goal come from their
markers (marker pose + marker-to-object offset), smoothed by an exponential filter; object 2 is
zeros where the task has none, as in Meta-World. Each object carries several markers; each
detected one votes for the object's origin (the marker's pose applied to the origin's fixed
offset in the marker's frame, `sim.objects`).

A thing not seen keeps its last position ("hold") for up to `stop_after` seconds, then the
builder reports "stop": a policy is never fed a position older than that. Things that move
only when the arm reaches them are held longer: the goal (`goal_stop_after`; fixed for the
episode, covered on arrival) and objects with their own `hold_s` (the nail, covered by the
hammer that strikes it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ecd_robot.perception.aruco import MarkerPose
from ecd_robot.sim.frames import base_to_mw, hand_point_mw
from ecd_robot.sim.scenes import TaskScene


@dataclass
class Track:
    position: np.ndarray | None = None  # base frame, filtered
    seen_at: float | None = None


@dataclass
class ObservationBuilder:
    scene: TaskScene
    smoothing: float = 0.5  # weight of a new measurement in the exponential filter
    stop_after: float = 1.0  # s without seeing any of a thing's markers before refusing
    goal_stop_after: float = 5.0  # s for the goal marker (static; hidden on arrival)
    tracks: dict[str, Track] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Each marker votes for the origin of what it is stuck on, at a fixed offset in its frame.
        self._mounts: dict[int, tuple[str, np.ndarray]] = {}
        self._holds: dict[str, float] = {"goal": self.goal_stop_after}
        for obj in self.scene.objects:
            for mount in obj.markers:
                self._mounts[mount.marker_id] = (obj.name, obj.marker_offset(mount))
            self._holds[obj.name] = obj.hold_s if obj.hold_s is not None else self.stop_after
        self._mounts[self.scene.goal_marker_id] = ("goal", np.zeros(3))
        self.tracks = {name: Track() for name, _ in self._mounts.values()}

    def update(self, detections: dict[int, MarkerPose], now: float) -> None:
        """Fold one frame's detections into the tracks (the mean of an object's markers)."""
        votes: dict[str, list[np.ndarray]] = {}
        for marker_id, pose in detections.items():
            if marker_id not in self._mounts:
                continue
            name, offset = self._mounts[marker_id]
            t = pose.T_base_marker
            votes.setdefault(name, []).append(t[:3, 3] + t[:3, :3] @ offset)
        for name, measured in votes.items():
            track, position = self.tracks[name], np.mean(measured, axis=0)
            if track.position is None:
                track.position = position
            else:
                track.position = (1 - self.smoothing) * track.position + self.smoothing * position
            track.seen_at = now

    def status(self, now: float) -> tuple[str, list[str]]:
        """("ok" | "hold" | "stop", the objects not seen at `now`)."""
        missing = [n for n, t in self.tracks.items() if t.seen_at is None or t.seen_at < now]
        never = [n for n in missing if self.tracks[n].seen_at is None]
        stale = [
            n for n in missing if n not in never and now - self.tracks[n].seen_at > self._limit(n)
        ]
        if never or stale:
            return "stop", missing
        return ("hold" if missing else "ok"), missing

    def _limit(self, name: str) -> float:
        return self._holds[name]

    def observation(self, tcp_base: np.ndarray) -> np.ndarray:
        """The 12-D observation; call only when `status` is not "stop"."""
        objects = [self.tracks[obj.name].position for obj in self.scene.objects]
        obj1 = base_to_mw(objects[0])
        obj2 = base_to_mw(objects[1]) if len(objects) > 1 else np.zeros(3)
        goal = base_to_mw(self.tracks["goal"].position) - np.array(self.scene.goal_marker_offset_mw)
        hand = hand_point_mw(tcp_base, self.scene.hand_above_tcp)
        return np.concatenate([hand, obj1, obj2, goal]).astype(np.float32)
