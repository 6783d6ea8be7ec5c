"""Camera calibration for deployment: intrinsics from ChArUco views, eye-to-hand extrinsics
(T_base_cam) from a board held by the gripper, saved as YAML with residuals and metadata, and
the bounds a calibration must meet to be saved.

`calibrate_from_views` takes real images and TCP poses (`capture_views`, the operator moving
the arm) or simulated ones (`deploy.sim_calibration`, where the result is also checked against
the simulated camera's true model).
"""

from __future__ import annotations

import datetime
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from ecd_robot.errors import ConfigError
from ecd_robot.perception.camera import CameraModel
from ecd_robot.robot.kinematics import rotation_angle_deg
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW

# A board of a different dictionary from the scene markers, so the two never confuse each other.
BOARD_DICTIONARY = cv2.aruco.DICT_5X5_100
BOARD_SQUARES = (5, 7)
SQUARE_M, MARKER_M = 0.04, 0.03  # a 0.2 x 0.28 m board (A4), large in a 0.7 m view
PIXELS_PER_M = 4000
MARGIN_PX = 40
CALIBRATION_FORMAT = "ecd-camera-calibration"


def charuco_board() -> cv2.aruco.CharucoBoard:
    dictionary = cv2.aruco.getPredefinedDictionary(BOARD_DICTIONARY)
    return cv2.aruco.CharucoBoard(BOARD_SQUARES, SQUARE_M, MARKER_M, dictionary)


def board_image() -> np.ndarray:
    """The printed board at PIXELS_PER_M, with a white margin (uint8 grey)."""
    cols, rows = BOARD_SQUARES
    size = (round(cols * SQUARE_M * PIXELS_PER_M) + 2 * MARGIN_PX,
            round(rows * SQUARE_M * PIXELS_PER_M) + 2 * MARGIN_PX)  # fmt: skip
    return charuco_board().generateImage(size, marginSize=MARGIN_PX, borderBits=1)


@dataclass(frozen=True)
class View:
    """One calibration image and the robot's flange pose (T_base_tool0) when it was taken."""

    image: np.ndarray
    T_base_tool0: np.ndarray
    q: np.ndarray | None = None  # the arm's joints, where known (simulated views)


@dataclass(frozen=True)
class Calibration:
    camera: CameraModel
    reprojection_rms_px: float
    views_used: int
    camera_name: str
    created: str
    rig: str = ""  # what the camera was mounted as when calibrated; a change makes it stale

    def save(self, path: Path) -> None:
        problem = implausible_camera(self.camera)
        if problem is not None:  # never saved, so never loaded into a deployment
            raise ConfigError(f"calibration not saved to {path}: {problem}")
        path.parent.mkdir(parents=True, exist_ok=True)
        data = {
            "format": CALIBRATION_FORMAT,
            "camera": self.camera_name,
            "created": self.created,
            "image_size": [self.camera.width, self.camera.height],
            "K": self.camera.K.tolist(),
            "dist": self.camera.dist.ravel().tolist(),
            "T_base_cam": self.camera.T_base_cam.tolist(),
            "reprojection_rms_px": self.reprojection_rms_px,
            "views_used": self.views_used,
            "rig": self.rig,
        }
        path.write_text(yaml.safe_dump(data, sort_keys=False))


MAX_CAMERA_DISTANCE_M = 3.0  # a camera that sees the 640x480 markers is within this of the base


def implausible_camera(camera: CameraModel) -> str | None:
    """What makes a camera model unusable, in words, or None. Checked at load and before a
    calibration is saved: finite, positive intrinsics with the principal point in the image; a
    rigid camera pose (orthonormal rotation, det +1) within MAX_CAMERA_DISTANCE_M of the base;
    the safety workspace's centre in front of the camera and near its view. A pose 5 m off
    was accepted once and put the puck 4.5 m away, every step clipped at the workspace box."""
    K, dist, T = (np.asarray(a, dtype=float) for a in (camera.K, camera.dist, camera.T_base_cam))
    if (
        K.shape != (3, 3)
        or T.shape != (4, 4)
        or dist.ndim != 1
        or dist.size not in (4, 5, 8, 12, 14)
    ):
        return f"shapes K {K.shape}, T_base_cam {T.shape}, dist {dist.shape} are not a camera's"
    if not (np.isfinite(K).all() and np.isfinite(dist).all() and np.isfinite(T).all()):
        return "it holds NaN or infinite values"
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0 and 0.5 < fx / fy < 2.0):
        return f"focal lengths fx {fx:g}, fy {fy:g} px are not positive and alike"
    if not (0 < cx < camera.width and 0 < cy < camera.height):
        size = f"{camera.width}x{camera.height}"
        return f"principal point ({cx:g}, {cy:g}) px lies outside the {size} image"
    rotation, position = T[:3, :3], T[:3, 3]
    if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-4 or np.linalg.det(rotation) < 0:
        return "T_base_cam's rotation is not a rotation (not orthonormal with det +1)"
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        return "T_base_cam's last row is not 0 0 0 1"
    if np.linalg.norm(position) > MAX_CAMERA_DISTANCE_M:
        return (f"the camera is {np.linalg.norm(position):.1f} m from the robot base (at most "
                f"{MAX_CAMERA_DISTANCE_M:g} m for a camera that reads the markers)")  # fmt: skip
    centre = (np.array(WORKSPACE_LOW) + np.array(WORKSPACE_HIGH)) / 2
    in_camera = rotation.T @ (centre - position)
    if in_camera[2] <= 0:
        return "the workspace lies behind the camera"
    u, v = fx * in_camera[0] / in_camera[2] + cx, fy * in_camera[1] / in_camera[2] + cy
    if not (
        -camera.width / 2 < u < 1.5 * camera.width and -camera.height / 2 < v < 1.5 * camera.height
    ):
        return f"the workspace's centre projects to ({u:.0f}, {v:.0f}) px, far outside the image"
    return None


def load_calibration(
    path: Path, camera_name: str, image_size: tuple[int, int], rig: str = ""
) -> Calibration:
    """A saved calibration, refusing a missing/corrupt file, one from another camera, or a
    stale one (the camera's mounting `rig` changed since)."""
    how = "make one with `ecd calibrate --sim --task TASK` (or pass --ground-truth-calibration)"
    if not path.exists():
        raise ConfigError(f"no camera calibration at {path}; {how}")
    if path.is_dir():
        raise ConfigError(f"calibration {path} is a directory; give the calibration YAML file")
    try:
        data = yaml.safe_load(path.read_text())
        if data.get("format") != CALIBRATION_FORMAT:
            raise ValueError(f"format {data.get('format')!r}")
        camera = CameraModel(
            np.array(data["K"], float), np.array(data["dist"], float), *data["image_size"],
            np.array(data["T_base_cam"], float),
        )  # fmt: skip
    except (OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError) as exc:
        raise ConfigError(
            f"calibration {path} is not a valid calibration file ({exc}); {how}"
        ) from exc
    problem = implausible_camera(camera)
    if problem is not None:
        raise ConfigError(f"calibration {path} is implausible: {problem}; {how}")
    if data["camera"] != camera_name or tuple(data["image_size"]) != tuple(image_size):
        raise ConfigError(
            f"calibration {path} is for camera {data['camera']!r} at {data['image_size']}, not "
            f"{camera_name!r} at {list(image_size)}; {how}"
        )
    if rig and data.get("rig") != rig:
        raise ConfigError(
            f"calibration {path} is stale: the camera was re-mounted since ({data.get('rig')!r} "
            f"then, {rig!r} now); {how}"
        )
    return Calibration(camera, float(data["reprojection_rms_px"]), int(data["views_used"]),
                       data["camera"], str(data["created"]), data.get("rig", ""))  # fmt: skip


def _board_points(views: list[View], board, K=None, dist=None):
    """Per usable view: (object points, image points, view)."""
    detector = cv2.aruco.CharucoDetector(board)
    found = []
    for view in views:
        gray = cv2.cvtColor(view.image, cv2.COLOR_RGB2GRAY) if view.image.ndim == 3 else view.image
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < 8:
            continue
        obj, img = board.matchImagePoints(corners, ids)
        found.append((obj.reshape(-1, 3), img.reshape(-1, 2), view))
    return found


def calibrate_from_views(views: list[View], camera_name: str, rig: str = "") -> Calibration:
    """Intrinsics (calibrateCamera on ChArUco corners), then eye-to-hand T_base_cam
    (calibrateHandEye with base->flange in place of flange->base, as for a static camera)."""
    board = charuco_board()
    found = _board_points(views, board)
    if len(found) < 6:
        raise ConfigError(f"only {len(found)} views show the board well; need at least 6")
    height, width = views[0].image.shape[:2]
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(
        [f[0].astype(np.float32) for f in found], [f[1].astype(np.float32) for f in found],
        (width, height), None, None,
    )  # fmt: skip
    r_base2tool, t_base2tool, r_board2cam, t_board2cam = [], [], [], []
    for (_, _, view), rvec, tvec in zip(found, rvecs, tvecs, strict=True):
        inverse = np.linalg.inv(view.T_base_tool0)
        r_base2tool.append(inverse[:3, :3])
        t_base2tool.append(inverse[:3, 3])
        r_board2cam.append(cv2.Rodrigues(rvec)[0])
        t_board2cam.append(tvec.ravel())
    r_cam, t_cam = cv2.calibrateHandEye(
        r_base2tool, t_base2tool, r_board2cam, t_board2cam, method=cv2.CALIB_HAND_EYE_PARK
    )
    t_base_cam = np.eye(4)
    t_base_cam[:3, :3], t_base_cam[:3, 3] = r_cam, t_cam.ravel()
    camera = CameraModel(K, dist.ravel(), width, height, t_base_cam)
    created = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    return Calibration(camera, float(rms), len(found), camera_name, created, rig)


# What a calibration must meet to be saved (`ecd calibrate`): reprojection RMS below this on
# every camera, and, in simulation where the true camera is known, T_base_cam within these.
MAX_REPROJECTION_RMS_PX = 0.5
MAX_SIM_POSITION_ERROR_M = 0.005
MAX_SIM_ROTATION_ERROR_DEG = 0.5


def acceptance_problem(result: Calibration, truth: CameraModel | None = None) -> str | None:
    """Why `result` may not be saved, in words, or None. With the `truth` (simulation), its
    extrinsics must also lie within MAX_SIM_POSITION_ERROR_M and MAX_SIM_ROTATION_ERROR_DEG."""
    if truth is not None:
        position, rotation = extrinsic_error(result.camera, truth)
        if not (
            result.reprojection_rms_px < MAX_REPROJECTION_RMS_PX
            and position < MAX_SIM_POSITION_ERROR_M
            and rotation < MAX_SIM_ROTATION_ERROR_DEG
        ):
            return (
                f"calibration outside its bounds (RMS < {MAX_REPROJECTION_RMS_PX:g} px, "
                f"< {1000 * MAX_SIM_POSITION_ERROR_M:g} mm, < {MAX_SIM_ROTATION_ERROR_DEG:g} deg): "
                "not saved"
            )
        return None
    if result.reprojection_rms_px >= MAX_REPROJECTION_RMS_PX:
        return (f"reprojection RMS is {MAX_REPROJECTION_RMS_PX:g} px or more: not saved (sharper, "
                "more varied views; check the board's printed square size)")  # fmt: skip
    return None


def save_if_accepted(result: Calibration, out: Path, truth: CameraModel | None = None) -> None:
    """Save `result` to `out` only within the acceptance bounds; otherwise ConfigError and
    nothing written."""
    problem = acceptance_problem(result, truth)
    if problem is not None:
        raise ConfigError(problem)
    result.save(out)


def extrinsic_error(calibrated: CameraModel, truth: CameraModel) -> tuple[float, float]:
    """(position error m, rotation error deg) of T_base_cam against the truth."""
    position = float(np.linalg.norm(calibrated.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3]))
    rotation = rotation_angle_deg(calibrated.T_base_cam[:3, :3], truth.T_base_cam[:3, :3])
    return position, rotation


def capture_views(
    read_pose: Callable[[], np.ndarray],
    grab_frame: Callable[[], np.ndarray],
    count: int,
    before_each: Callable[[int], None],
) -> list[View]:
    """Views for `calibrate_from_views` on a real arm: before each, `before_each(i)` lets the
    operator place the board (freedrive or pendant: ecd sends no motion), then one frame and the
    arm's pose are taken together. Any fixed pose on the arm serves (the flange or the TCP):
    hand-eye calibration solves for the board's mount relative to it."""
    if count < 6:
        raise ConfigError(f"need at least 6 views for calibration, got {count}")
    views = []
    for i in range(count):
        before_each(i)
        views.append(View(grab_frame(), np.asarray(read_pose(), float)))
    return views
