"""The 12-D Meta-World observation from what the robot measures and the camera sees.

Layout (Continual World's cw12): hand (the TCP), object 1, object 2, goal, each xyz in Meta-World
coordinates. Objects and goal come from their markers (marker pose + marker-to-object offset),
smoothed by an exponential filter; object 2 is zeros where the task has none, as in Meta-World.
A marker not seen keeps its last position for `hold_after`... `stop_after` seconds, then the
builder reports "stop": a policy is never fed a position older than that.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ecd_robot.perception.aruco import MarkerPose
from ecd_robot.sim.frames import base_to_mw
from ecd_robot.sim.scenes import TaskScene


@dataclass
class Track:
    position: np.ndarray | None = None  # base frame, filtered
    seen_at: float | None = None


@dataclass
class ObservationBuilder:
    scene: TaskScene
    smoothing: float = 0.5  # weight of a new measurement in the exponential filter
    stop_after: float = 1.0  # s without seeing a marker before the observation is refused
    tracks: dict[int, Track] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ids = [obj.marker_id for obj in self.scene.objects] + [self.scene.goal_marker_id]
        self.tracks = {marker_id: Track() for marker_id in ids}
        self._offsets = {obj.marker_id: obj.marker_offset for obj in self.scene.objects}
        self._offsets[self.scene.goal_marker_id] = np.zeros(3)

    def update(self, detections: dict[int, MarkerPose], now: float) -> None:
        """Fold one frame's detections into the tracks."""
        for marker_id, track in self.tracks.items():
            pose = detections.get(marker_id)
            if pose is None:
                continue
            measured = (
                pose.T_base_marker[:3, 3] + pose.T_base_marker[:3, :3] @ self._offsets[marker_id]
            )
            if track.position is None:
                track.position = measured
            else:
                track.position = (1 - self.smoothing) * track.position + self.smoothing * measured
            track.seen_at = now

    def status(self, now: float) -> tuple[str, list[int]]:
        """("ok" | "hold" | "stop", the marker ids not seen in this frame's window)."""
        missing = [i for i, t in self.tracks.items() if t.seen_at is None or t.seen_at < now]
        never = [i for i in missing if self.tracks[i].seen_at is None]
        stale = [
            i for i in missing if i not in never and now - self.tracks[i].seen_at > self.stop_after
        ]
        if never or stale:
            return "stop", missing
        return ("hold" if missing else "ok"), missing

    def observation(self, tcp_base: np.ndarray) -> np.ndarray:
        """The 12-D observation; call only when `status` is not "stop"."""
        objects = [self.tracks[obj.marker_id].position for obj in self.scene.objects]
        obj1 = base_to_mw(objects[0])
        obj2 = base_to_mw(objects[1]) if len(objects) > 1 else np.zeros(3)
        goal = base_to_mw(self.tracks[self.scene.goal_marker_id].position)
        return np.concatenate([base_to_mw(tcp_base), obj1, obj2, goal]).astype(np.float32)
