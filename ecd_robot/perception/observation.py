"""The 12-D Meta-World observation from what the robot measures and the camera sees.

Layout (Continual World's cw12): hand (the TCP, or the task's `hand_above_tcp` above it),
object 1, object 2, goal, each xyz in Meta-World coordinates. Objects and goal come from their
markers, smoothed by an exponential filter; object 2 is zeros where the task has none, as in
Meta-World. Each object carries several markers at known places on it (`world.objects`):
- an object that `fit_markers_together` (the hammer), seen by two or more, is located by one
  PnP over all their corners (the markers as one rigid pattern), which needs the camera model
  (`update(..., camera)`);
- otherwise each detected marker votes for the origin (its pose applied to the origin's fixed
  offset in its frame) and the votes are averaged.
A single small marker's pose is weakest in its tilt, and its vote carries that tilt to the
origin: the hammer's head markers, 16 cm from its origin, put the origin's height off by up to
10 mm at rest. One fit over markers spread along the object measures the tilt over their spread
instead. Measured on the hammer at rest (calibrated camera), seeds 5000-5029: height error std
1.3 mm against 2.6 for the votes of the same three markers; on seeds 0-39 the two were alike
(2.0 and 1.7 mm). In closed loop (seeds 6000-6029) the fit gave 30/30 episodes, the votes 29/30.
For the puck's two small markers beside its origin the votes are better (std 1.3 against
2.7 mm), so objects choose.

A thing not seen keeps its last position ("hold") for up to `stop_after` seconds, then the
builder reports "stop": a policy is never fed a position older than that. An object the gripper
holds (`follow_grasp`) moves with the hand while it is unseen, for up to `carried_stop_after`:
the fingers cover its top marker and, carried past the push-wall's wall, the wall hides the
rest (3 of 30 push-wall episodes stopped so, with the puck in the grasp). Things that move
only when the arm reaches them are held longer: the goal (`goal_stop_after`; fixed for the
episode, covered on arrival) and objects with their own `hold_s` (the nail, covered by the
hammer that strikes it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ecd_robot.perception.aruco import MarkerPose, marker_object_points, rigid_pose
from ecd_robot.perception.camera import CameraModel
from ecd_robot.world.frames import base_to_mw, hand_point_mw
from ecd_robot.world.markers import marker_side
from ecd_robot.world.objects import FACE_QUAT, MarkerMount, SceneObject, quat_matrix
from ecd_robot.world.tasks import TaskScene


def marker_corners_on_object(obj: SceneObject, mount: MarkerMount) -> np.ndarray:
    """A marker's four corners (4x3, in `marker_object_points` order) in the object's frame."""
    rotation = quat_matrix(FACE_QUAT[mount.face])
    corners = marker_object_points(marker_side(mount.plate))
    return obj.marker_centre(mount) + corners @ rotation.T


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
    # A joint fit that reprojects worse than this (a misread marker among them) is not used;
    # the votes are. Good fits reproject within 0.4 px (30 hammer scenes: median 0.25).
    max_rigid_rms_px: float = 2.0
    # A free object within this of the TCP when a grasp holds is taken to be in it.
    grasp_radius: float = 0.08  # m (the hammer's origin lies ~6 cm from the TCP that holds it)
    carried_stop_after: float = 5.0  # s a held object may stay unseen, following the hand
    tracks: dict[str, Track] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Each marker votes for the origin of what it is stuck on, at a fixed offset in its frame.
        self._mounts: dict[int, tuple[str, np.ndarray]] = {}
        self._holds: dict[str, float] = {"goal": self.goal_stop_after}
        self._corners: dict[int, np.ndarray] = {}  # marker id -> its corners, object frame
        for obj in self.scene.objects:
            for mount in obj.markers:
                self._mounts[mount.marker_id] = (obj.name, obj.marker_offset(mount))
                if obj.fit_markers_together:
                    self._corners[mount.marker_id] = marker_corners_on_object(obj, mount)
            self._holds[obj.name] = obj.hold_s if obj.hold_s is not None else self.stop_after
        self._mounts[self.scene.goal_marker_id] = ("goal", np.zeros(3))
        self.tracks = {name: Track() for name, _ in self._mounts.values()}
        self._free = [obj.name for obj in self.scene.objects if obj.slide is None]
        self._held: dict[str, np.ndarray] = {}  # held object -> its offset from the TCP

    def update(
        self, detections: dict[int, MarkerPose], now: float, camera: CameraModel | None = None
    ) -> None:
        """Fold one frame's detections into the tracks. With the `camera` the frame was taken
        by, an object seen by two or more markers is located by one fit over all their corners;
        without it (or with one marker), by the mean of its markers' votes."""
        seen: dict[str, list[MarkerPose]] = {}
        for marker_id, pose in detections.items():
            if marker_id in self._mounts:
                seen.setdefault(self._mounts[marker_id][0], []).append(pose)
        for name, poses in seen.items():
            position = self._rigid_origin(poses, camera)
            if position is None:
                position = np.mean([self._vote(pose) for pose in poses], axis=0)
            track = self.tracks[name]
            if track.position is None:
                track.position = position
            else:
                track.position = (1 - self.smoothing) * track.position + self.smoothing * position
            track.seen_at = now

    def _vote(self, pose: MarkerPose) -> np.ndarray:
        """Where one marker puts the origin of what it is stuck on."""
        t = pose.T_base_marker
        return t[:3, 3] + t[:3, :3] @ self._mounts[pose.marker_id][1]

    def _rigid_origin(
        self, poses: list[MarkerPose], camera: CameraModel | None
    ) -> np.ndarray | None:
        """The object's origin from one PnP over the corners of its detected markers; None for
        an object located by votes, with fewer than two markers, no camera, or a fit that does
        not reproject well."""
        usable = [p for p in poses if p.corners is not None and p.marker_id in self._corners]
        if camera is None or len(usable) < 2:
            return None
        fit = rigid_pose(
            np.concatenate([self._corners[p.marker_id] for p in usable]),
            np.concatenate([p.corners for p in usable]),
            camera,
        )
        if fit is None or fit[1] > self.max_rigid_rms_px:
            return None
        return fit[0][:3, 3]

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

    def follow_grasp(self, tcp_base: np.ndarray, holding: bool, now: float) -> None:
        """After `update`: while the gripper is closed (`holding`), a free object that was seen
        near the TCP moves with the hand whenever it is unseen, at the offset it was last seen
        at. Opening the gripper ends it; a grasp that missed is found out when the object is
        seen again (its measurement replaces the estimate at once)."""
        if not holding:
            self._held.clear()
            return
        tcp = np.asarray(tcp_base, dtype=float)
        for name in self._free:
            track = self.tracks[name]
            if track.position is None or track.seen_at is None:
                continue
            seen_now = track.seen_at >= now
            if name not in self._held:
                recent = now - track.seen_at <= self._holds[name]
                if recent and np.linalg.norm(track.position - tcp) <= self.grasp_radius:
                    self._held[name] = track.position - tcp
            elif seen_now:
                self._held[name] = track.position - tcp  # the grasp may have slipped
            else:
                track.position = tcp + self._held[name]

    def _limit(self, name: str) -> float:
        return self.carried_stop_after if name in self._held else self._holds[name]

    def observation(self, tcp_base: np.ndarray) -> np.ndarray:
        """The 12-D observation; call only when `status` is not "stop"."""
        objects = [base_to_mw(self.tracks[obj.name].position) for obj in self.scene.objects]
        goal = base_to_mw(self.tracks["goal"].position) - np.array(self.scene.goal_marker_offset_mw)
        return observation_12d(self.scene, tcp_base, objects, goal)


def observation_12d(
    scene: TaskScene, tcp_base: np.ndarray, objects_mw: list[np.ndarray], goal_mw: np.ndarray
) -> np.ndarray:
    """Continual World's 12-D layout, [hand, object 1, object 2 (zeros if none), goal], all in
    Meta-World coordinates, from the TCP (base frame) and the objects' and goal's positions,
    perceived or (in a simulator, an emulator) true."""
    obj1 = np.asarray(objects_mw[0], dtype=float)
    obj2 = np.asarray(objects_mw[1], dtype=float) if len(objects_mw) > 1 else np.zeros(3)
    hand = hand_point_mw(tcp_base, scene.hand_above_tcp)
    return np.concatenate([hand, obj1, obj2, np.asarray(goal_mw, dtype=float)]).astype(np.float32)
