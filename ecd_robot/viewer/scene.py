"""The 3-D scene of a recorded episode in Viser, built from our MJCF: the UR5e's visual geoms
posed by MuJoCo's kinematics from the recorded joints, the task's fixed geometry, the workspace
box, and what perception saw (objects, goal, markers, the camera with its frame)."""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh
import viser

from ecd_robot.drivers.mujoco_driver import ARM_BODIES, GRIPPER_BODIES
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.sim.scenes import build_scene
from ecd_robot.world.frames import mw_to_base
from ecd_robot.world.tasks import task_scene
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW


def _wxyz(matrix: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.asarray(matrix, float).ravel())
    return quat


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(255 * c) for c in rgba[:3])


def add_geom(server: viser.ViserServer, name: str, model: mujoco.MjModel, geom: int):
    """One MuJoCo primitive as a Viser node (None for planes and meshes, which we never use)."""
    kind, size, color = model.geom_type[geom], model.geom_size[geom], _rgb(model.geom_rgba[geom])
    if kind == mujoco.mjtGeom.mjGEOM_BOX:
        return server.scene.add_box(name, color=color, dimensions=tuple(2 * size))
    if kind == mujoco.mjtGeom.mjGEOM_SPHERE:
        return server.scene.add_icosphere(name, radius=float(size[0]), color=color)
    if kind in (mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_CAPSULE):
        radius, height = float(size[0]), float(2 * size[1])
        mesh = (
            trimesh.creation.cylinder(radius=radius, height=height, sections=24)
            if kind == mujoco.mjtGeom.mjGEOM_CYLINDER
            else trimesh.creation.capsule(radius=radius, height=height, count=[12, 12])
        )
        return server.scene.add_mesh_simple(name, mesh.vertices, mesh.faces, color=color)
    return None


class EpisodeScene:
    """The nodes of one task's scene; `show(q, gripper_closed, step)` poses them."""

    def __init__(self, server: viser.ViserServer, task: str) -> None:
        self.server, self.task = server, task
        self.scene = task_scene(task)
        self.model = build_scene(task)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key("home").id)
        server.scene.set_up_direction("+z")
        server.scene.add_grid("/table", width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        self._robot: list[tuple[int, object]] = []
        robot_bodies = {self.model.body(n).id for n in (*ARM_BODIES, *GRIPPER_BODIES)}
        fixtures = {self.model.body("goal_fixture").id} if self.scene.goal_fixture else set()
        fixed = {0, self.model.body("table").id}  # the world and the table with its boxes
        # Geoms that move with the goal hang under this node; it follows the observed goal.
        self.fixture_root = server.scene.add_frame("/goal_fixture", show_axes=False)
        mujoco.mj_kinematics(self.model, self.data)
        for g in range(self.model.ngeom):
            body = self.model.geom_bodyid[g]
            if body in robot_bodies and self.model.geom_group[g] == 2:  # the visual geoms
                handle = add_geom(server, f"/robot/geom_{g}", self.model, g)
                if handle is not None:
                    self._robot.append((g, handle))
            elif body in fixed and self.model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE:
                handle = add_geom(server, f"/fixed/geom_{g}", self.model, g)
                if handle is not None:  # walls and the nail box: where they were built
                    handle.position = self.data.geom_xpos[g]
                    handle.wxyz = _wxyz(self.data.geom_xmat[g])
            elif body in fixtures:
                handle = add_geom(server, f"/goal_fixture/geom_{g}", self.model, g)
                if handle is not None:  # relative to the goal point
                    handle.position = self.model.geom_pos[g]
                    handle.wxyz = self.model.geom_quat[g]
        low, high = np.array(WORKSPACE_LOW), np.array(WORKSPACE_HIGH)
        server.scene.add_box("/workspace", color=(255, 160, 0), dimensions=tuple(high - low),
                             position=tuple((low + high) / 2), wireframe=True)  # fmt: skip
        self.tcp = server.scene.add_icosphere("/tcp/measured", radius=0.012, color=(40, 200, 60))
        self.goal = server.scene.add_icosphere("/tcp/goal", radius=0.012, color=(255, 140, 0),
                                               opacity=0.6)  # fmt: skip
        self.objects = [
            server.scene.add_icosphere(
                f"/seen/{obj.name}", radius=0.02, color=(220, 40, 40), opacity=0.7
            )
            for obj in self.scene.objects
        ]
        self.task_goal = server.scene.add_icosphere("/seen/goal", radius=0.015, color=(40, 90, 255))
        self.camera = None
        self._markers: dict[int, object] = {}

    def show_robot(self, q: np.ndarray, gripper_closed: bool) -> None:
        self.data.qpos[:6] = q
        for joint in desc.FINGER_JOINTS:
            adr = self.model.joint(joint).qposadr[0]
            self.data.qpos[adr] = 0.0 if gripper_closed else desc.FINGER_TRAVEL
        mujoco.mj_kinematics(self.model, self.data)
        for geom, handle in self._robot:
            handle.position = self.data.geom_xpos[geom]
            handle.wxyz = _wxyz(self.data.geom_xmat[geom])

    def show_step(self, step: dict) -> None:
        """What one policy step saw and commanded (a `RecordedEpisode.step_at` dict)."""
        obs = step.get("obs")
        if obs is not None:
            for i, handle in enumerate(self.objects):
                handle.position = mw_to_base(obs[3 + 3 * i : 6 + 3 * i])
            self.task_goal.position = mw_to_base(obs[9:12])
            self.fixture_root.position = mw_to_base(obs[9:12])
        if step.get("tcp") is not None:
            self.tcp.position = step["tcp"]
        if step.get("goal") is not None:
            self.goal.position = step["goal"]
        for marker_id, pose in step.get("markers", {}).items():
            if marker_id not in self._markers:
                self._markers[marker_id] = self.server.scene.add_frame(
                    f"/markers/{marker_id}", axes_length=0.04, axes_radius=0.003
                )
            self._markers[marker_id].position = pose[:3, 3]
            self._markers[marker_id].wxyz = _wxyz(pose[:3, :3])
        seen = set(step.get("markers", {}))
        for marker_id, handle in self._markers.items():
            handle.visible = marker_id in seen

    def show_camera(self, T_base_cam: np.ndarray, image: np.ndarray | None, fov_y: float) -> None:
        """The camera's frustum where calibration puts it, with the frame it took."""
        # OpenCV camera axes (z forward, y down) are what Viser's frustum uses too.
        if self.camera is None:
            aspect = 640 / 480 if image is None else image.shape[1] / image.shape[0]
            self.camera = self.server.scene.add_camera_frustum(
                "/camera", fov=fov_y, aspect=aspect, scale=0.12, thickness=0.003, image=image
            )
        elif image is not None:
            self.camera.image = image
        self.camera.position = T_base_cam[:3, 3]
        self.camera.wxyz = _wxyz(T_base_cam[:3, :3])
