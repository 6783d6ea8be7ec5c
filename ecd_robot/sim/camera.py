"""A simulated MuJoCo camera: its exact pinhole model (for checks and ground-truth deployments),
where it sees the marker corners, and its offscreen renders."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ecd_robot.perception.aruco import marker_object_points
from ecd_robot.perception.camera import CameraModel
from ecd_robot.world.markers import marker_side

# MuJoCo cameras look along -z with +y up; OpenCV's look along +z with +y down.
R_MJ_CV = np.diag([1.0, -1.0, -1.0])


def sim_camera_truth(
    model: mujoco.MjModel, data: mujoco.MjData, camera: str, width: int, height: int
) -> CameraModel:
    """The exact model of a MuJoCo camera: square pixels, no distortion, pose from the sim."""
    cam = model.camera(camera)
    fy = (height / 2) / math.tan(math.radians(float(cam.fovy[0])) / 2)
    # The optical axis meets the image at its geometric centre, which in OpenCV's convention
    # (pixel centres at whole numbers) is (w - 1) / 2, (h - 1) / 2; w / 2 put the projected
    # marker corners half a pixel off those seen in MuJoCo's renders (tests/test_sim_perception).
    K = np.array([[fy, 0.0, (width - 1) / 2], [0.0, fy, (height - 1) / 2], [0.0, 0.0, 1.0]])
    t = np.eye(4)
    t[:3, :3] = data.cam_xmat[cam.id].reshape(3, 3) @ R_MJ_CV
    t[:3, 3] = data.cam_xpos[cam.id]
    return CameraModel(K, np.zeros(5), width, height, t)


def sim_marker_corners(
    model: mujoco.MjModel, data: mujoco.MjData, camera: CameraModel
) -> dict[int, np.ndarray]:
    """Where `camera` (a true model, `sim_camera_truth`) sees each marker's black-square corners
    (id -> 4x2 px, in `marker_object_points` order), for every marker plate in front of it: the
    truth detected corners are checked against. A plate is a thin box whose +z face shows the
    marker (material `aruco_<id>`)."""
    world_to_cam = np.linalg.inv(camera.T_base_cam)
    corners: dict[int, np.ndarray] = {}
    for geom in range(model.ngeom):
        material = model.geom_matid[geom]
        name = model.material(material).name if material >= 0 else ""
        if not name.startswith("aruco_"):
            continue
        half_plate, _, half_thickness = model.geom_size[geom]
        # The black square's corners on the face that shows the marker.
        local = marker_object_points(marker_side(2 * half_plate)) + np.array([0, 0, half_thickness])
        world = data.geom_xpos[geom] + local @ data.geom_xmat[geom].reshape(3, 3).T
        in_camera = world @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        if (in_camera[:, 2] <= 0).any():
            continue
        pixels = in_camera @ camera.K.T
        corners[int(name.removeprefix("aruco_"))] = pixels[:, :2] / pixels[:, 2:]
    return corners


class SimCamera:
    """Offscreen RGB renders of one MuJoCo camera (needs MUJOCO_GL=egl without a display)."""

    def __init__(self, model: mujoco.MjModel, camera: str, width: int, height: int) -> None:
        self.model, self.camera = model, camera
        self.renderer = mujoco.Renderer(model, height, width)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        self.renderer.update_scene(data, camera=self.camera)
        return self.renderer.render()

    def close(self) -> None:
        self.renderer.close()
