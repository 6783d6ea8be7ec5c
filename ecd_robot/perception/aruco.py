"""ArUco detection with corners fitted to the markers' edges, and per-marker pose by solvePnP
(IPPE_SQUARE).

A small square seen obliquely has two poses that reproject almost equally well (IPPE returns
both): the marker tilted one way or the other. Picking the one with the lower error, as plain
solvePnP does, flipped the normal in about one frame in ten at our camera, which moved the
object's centre (pushed back along the normal) by up to 15 mm. Where the marker's nominal normal
is known (a sticker on an object's top faces up), the detector picks the solution nearer to it
among those that reproject within `ambiguity_px` of the best.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ecd_robot.perception.camera import CameraModel
from ecd_robot.perception.edges import refine_quads
from ecd_robot.world.markers import dictionary


@dataclass(frozen=True)
class MarkerPose:
    marker_id: int
    T_base_marker: np.ndarray  # 4x4; marker frame: x right, y up, z out of the marker
    reprojection_px: float
    # The refined image corners (4x2, in `marker_object_points` order): what a PnP over all of
    # an object's markers uses. None where a pose was made without an image.
    corners: np.ndarray | None = None


def marker_object_points(side: float) -> np.ndarray:
    """Corner coordinates in the marker frame, in the order detectMarkers returns them."""
    h = side / 2
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)


class MarkerDetector:
    """Finds known markers (id -> black-square side in m) and returns their poses in `base`."""

    def __init__(
        self,
        sides: dict[int, float],
        normals: dict[int, np.ndarray] | None = None,  # id -> nominal normal, base frame
        ambiguity_px: float = 1.0,
    ) -> None:
        self.sides = sides
        self.normals = {
            i: np.asarray(n, float) / np.linalg.norm(n) for i, n in (normals or {}).items()
        }
        self.ambiguity_px = ambiguity_px
        params = cv2.aruco.DetectorParameters()
        # Sample each cell with 8x8 pixels when reading the bits (default 4): at a 45-degree
        # view the far goal marker was misread in 3 of 40 push scenes, 0 with 8.
        params.perspectiveRemovePixelPerCell = 8
        # Two adaptive-threshold windows (3 and 13 px) instead of OpenCV's three (3, 13, 23):
        # our markers are 15-50 px, and the 23 px pass found nothing the others did not. Over
        # the frames of one scripted episode per task, the same markers in every frame, corners
        # within 0.13 px, at 0.81-0.88 of the time with the other core busy, interleaved
        # (bench/perception_episodes.py, three runs; results/bench/README.md).
        params.adaptiveThreshWinSizeMin, params.adaptiveThreshWinSizeMax = 3, 13
        params.adaptiveThreshWinSizeStep = 10
        self.coarse = cv2.aruco.ArucoDetector(dictionary(), params)
        # OpenCV's own threads cost more than they save on one 640x480 frame: on the 2-core box
        # detection took 10.4 ms with its default threads and 6.4 ms with one (same frames). The
        # setting is process-wide; the deployment loop's only other OpenCV work is this.
        cv2.setNumThreads(1)

    def detect(self, rgb: np.ndarray, camera: CameraModel) -> dict[int, MarkerPose]:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        found: dict[int, MarkerPose] = {}
        for marker_id, quad in self._refined_corners(gray).items():
            pose = self._pose(quad, self.sides[marker_id], camera, self.normals.get(marker_id))
            if pose is not None:
                found[marker_id] = MarkerPose(marker_id, *pose, corners=quad)
        return found

    def _refined_corners(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        """Coarse detection on the frame, then each known marker's corners fitted to its four
        edges (`edges.refine_quads`); a marker whose edges do not confirm it is left out.

        The edge fit replaced OpenCV's AprilTag refinement, run in a crop around each marker
        (small ones resized twice). Against the corners projected from the simulator, over 20
        scenes per task (280 markers), the edge fit is within 0.03-0.04 px median of the truth
        and AprilTag's 0.42-0.56 px, which was shifted by +0.25 to +0.45 px in both axes; it
        confirmed the same markers, at about the same cost per frame (0.86-1.11x with the
        other core busy; `results/bench/README.md`)."""
        corners, ids, _ = self.coarse.detectMarkers(gray)
        if ids is None:
            return {}
        known = [k for k, marker_id in enumerate(ids.ravel()) if int(marker_id) in self.sides]
        if not known:
            return {}
        quads = np.stack([corners[k].reshape(4, 2) for k in known])
        refined, confirmed = refine_quads(gray, quads)
        return {int(ids.ravel()[k]): refined[j] for j, k in enumerate(known) if confirmed[j]}

    def _pose(
        self, image_points: np.ndarray, side: float, camera: CameraModel, normal: np.ndarray | None
    ):
        object_points = marker_object_points(side)
        count, rvecs, tvecs, errors = cv2.solvePnPGeneric(
            object_points, image_points, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
        if count == 0:
            return None
        errors = np.asarray(errors, float).ravel()
        best = int(np.argmin(errors))
        if normal is not None:
            plausible = [i for i in range(count) if errors[i] <= errors[best] + self.ambiguity_px]
            best = max(plausible, key=lambda i: self._normal_base(rvecs[i], camera) @ normal)
        t_cam_marker = np.eye(4)
        t_cam_marker[:3, :3] = cv2.Rodrigues(rvecs[best])[0]
        t_cam_marker[:3, 3] = np.asarray(tvecs[best]).ravel()
        return camera.T_base_cam @ t_cam_marker, float(errors[best])

    @staticmethod
    def _normal_base(rvec: np.ndarray, camera: CameraModel) -> np.ndarray:
        return camera.T_base_cam[:3, :3] @ cv2.Rodrigues(rvec)[0][:, 2]


def rigid_pose(
    object_points: np.ndarray, image_points: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, float] | None:
    """T_base_object from points known in an object's frame (N x 3, N >= 4, not all on one line)
    and where the camera sees them (N x 2): SQPnP (global, no initial guess) polished by
    Levenberg-Marquardt. Returns (pose, RMS reprojection error in px), or None if it fails."""
    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 1, 3)
    img = np.ascontiguousarray(image_points, dtype=np.float64).reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
    projected, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    rms = float(np.sqrt(np.mean(np.sum((projected - img) ** 2, axis=2))))
    t_cam_object = np.eye(4)
    t_cam_object[:3, :3] = cv2.Rodrigues(rvec)[0]
    t_cam_object[:3, 3] = np.asarray(tvec).ravel()
    return camera.T_base_cam @ t_cam_object, rms
