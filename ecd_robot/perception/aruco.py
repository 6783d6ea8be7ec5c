"""ArUco detection with AprilTag corner refinement and per-marker pose by solvePnP (IPPE_SQUARE).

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
from ecd_robot.sim.markers import dictionary


@dataclass(frozen=True)
class MarkerPose:
    marker_id: int
    T_base_marker: np.ndarray  # 4x4; marker frame: x right, y up, z out of the marker
    reprojection_px: float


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
        # AprilTag refinement: nearly unbiased corners (SUBPIX biases depth by ~1 cm at 1 m).
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
        # Sample each cell with 8x8 pixels when reading the bits (default 4): at this camera's
        # 45-degree view the far goal marker was misread in 3 of 40 push scenes, 0 with 8.
        params.perspectiveRemovePixelPerCell = 8
        self.detector = cv2.aruco.ArucoDetector(dictionary(), params)

    def detect(self, rgb: np.ndarray, camera: CameraModel) -> dict[int, MarkerPose]:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self.detector.detectMarkers(gray)
        found: dict[int, MarkerPose] = {}
        if ids is None:
            return found
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            side = self.sides.get(int(marker_id))
            if side is None:
                continue
            pose = self._pose(
                quad.reshape(4, 2).astype(np.float64),
                side,
                camera,
                self.normals.get(int(marker_id)),
            )
            if pose is not None:
                found[int(marker_id)] = MarkerPose(int(marker_id), *pose)
        return found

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
