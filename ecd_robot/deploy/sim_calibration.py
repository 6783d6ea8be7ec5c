"""Calibration in simulation: the task scene with a ChArUco board mounted on the gripper, the
arm moved through varied joint configurations, each view rendered; the result is checked against
the simulated camera's true model before it is saved (`ecd calibrate --sim`)."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ecd_robot.control.ik import TcpIk
from ecd_robot.perception.calibration import (
    PIXELS_PER_M,
    Calibration,
    View,
    board_image,
    calibrate_from_views,
)
from ecd_robot.perception.camera import CameraModel
from ecd_robot.robot.kinematics import HOME_Q
from ecd_robot.sim.camera import SimCamera, sim_camera_truth
from ecd_robot.sim.scenes import scene_spec
from ecd_robot.sim.textures import add_image_material
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, task_scene


def mount_board(spec: mujoco.MjSpec) -> None:
    """A ChArUco board held by the gripper, facing the scene camera at the tool-down pose."""
    image = board_image()
    material = add_image_material(spec, "charuco", np.repeat(image[:, :, None], 3, axis=2))
    half = [image.shape[1] / PIXELS_PER_M / 2, image.shape[0] / PIXELS_PER_M / 2, 0.001]
    spec.body("gripper").add_geom(
        name="charuco_board", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
        pos=[0.0, -0.06, 0.06], quat=[math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0],
        material=material, contype=0, conaffinity=0, mass=0.05,
    )  # fmt: skip


def simulated_views(task: str, count: int = 25, seed: int = 0) -> tuple[list[View], CameraModel]:
    """Renders of the board in the task scene at varied arm configurations, and the truth."""
    spec = scene_spec(task)
    mount_board(spec)
    model = spec.compile()
    data = mujoco.MjData(model)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    tool0 = model.site("tool0").id
    rng = np.random.default_rng(seed)
    ik = TcpIk()
    views = []
    try:
        for _ in range(count):
            mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
            # The TCP somewhere low over the workspace, then the wrist tilted: positions and
            # rotations both differ between views, as hand-eye calibration needs.
            ik.reset(HOME_Q)
            target = rng.uniform([-0.32, 0.36, 0.12], [-0.03, 0.56, 0.22])
            q = ik.solve(target, tolerance=1e-3, max_steps=800).q_cmd
            q[3:] += rng.uniform(-0.35, 0.35, 3)
            data.qpos[:6] = q
            mujoco.mj_forward(model, data)  # kinematics and camera poses; no time passes
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = data.site_xmat[tool0].reshape(3, 3), data.site_xpos[tool0]
            views.append(View(camera.render(data), pose, q.copy()))
        truth = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    finally:
        camera.close()
    return views, truth


def calibrate_sim(task: str, views: int = 25, seed: int = 0) -> tuple[Calibration, CameraModel]:
    """Calibrate `task`'s camera rig from `views` simulated views; (result, the true camera)."""
    rig = task_scene(task).camera
    images, truth = simulated_views(task, views, seed)
    return calibrate_from_views(images, "scene_camera", rig.describe()), truth
