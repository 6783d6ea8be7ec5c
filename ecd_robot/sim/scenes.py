"""The task world of `world.tasks` built in MuJoCo: our UR5e scene plus a task's objects mapped
into the robot's frame through `world.frames.t_base_mw`, ArUco marker plates on the objects and
the goal, and a static 640x480 RGB camera, composed with MjSpec at build time; placing a sampled
configuration, and Meta-World's success test on the simulated state.

Where a Meta-World fixture moves with the goal (the shelf), it is a mocap body placed with the
goal at every reset.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from ecd_robot.robot import ur5e_description as desc
from ecd_robot.sim.objects import add_object
from ecd_robot.sim.textures import add_marker_material
from ecd_robot.world.frames import base_to_mw, mw_to_base, vector_mw_to_base
from ecd_robot.world.objects import STICKER_THICKNESS
from ecd_robot.world.tasks import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    TaskScene,
    TaskState,
    goal_marker_position,
    task_scene,
)

QUAT_RZ_90 = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # Meta-World x -> base y


def _look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """wxyz of a MuJoCo camera at pos looking at target (camera -z forward, +y up)."""
    back = (pos - target) / np.linalg.norm(pos - target)
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, back]).ravel())
    return quat


def build_scene(task: str) -> mujoco.MjModel:
    """Our UR5e scene plus `task`'s objects, goal marker and camera, compiled."""
    return scene_spec(task).compile()


def scene_spec(task: str) -> mujoco.MjSpec:
    """The task scene as an MjSpec, for callers that add to it (e.g. a calibration board)."""
    scene = task_scene(task)
    spec = mujoco.MjSpec.from_file(str(desc.SCENE_PATH))
    spec.modelname = f"ur5e {task}"
    for obj in scene.objects:
        add_object(spec, obj, None if obj.slide is None else mw_to_base(obj.slide.anchor_mw))
    goal = spec.worldbody.add_body(name="goal", mocap=True, pos=[0, 0, -1])
    goal.add_geom(
        name="goal_marker", type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[scene.goal_plate / 2, scene.goal_plate / 2, STICKER_THICKNESS / 2],
        material=add_marker_material(spec, scene.goal_marker_id), contype=0, conaffinity=0,
    )  # fmt: skip
    table = spec.body("table")  # statics stand on the table (and move with its height)
    for box in scene.statics:
        table.add_geom(
            name=box.name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(box.half_size),
            pos=list(mw_to_base(box.pos_mw)), quat=QUAT_RZ_90,
            rgba=list(box.rgba),
        )  # fmt: skip
    if scene.goal_fixture:
        fixture = spec.worldbody.add_body(name="goal_fixture", mocap=True, pos=[0, 0, -2])
        for box in scene.goal_fixture:
            fixture.add_geom(
                name=box.name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(box.half_size),
                pos=list(vector_mw_to_base(np.array(box.pos_mw))), quat=QUAT_RZ_90,
                rgba=list(box.rgba),
            )  # fmt: skip
    rig = scene.camera
    spec.worldbody.add_camera(
        name="scene_camera", pos=list(rig.pos),
        quat=list(_look_at_quat(np.array(rig.pos), np.array(rig.target))), fovy=rig.fovy_deg,
    )  # fmt: skip
    spec.visual.global_.offwidth, spec.visual.global_.offheight = IMAGE_WIDTH, IMAGE_HEIGHT
    home = spec.key("home")  # extend the arm's keyframe: objects parked, goal marker hidden
    parked = [(0.0,) if o.slide else (0.0, 0.0, 1.0, 1, 0, 0, 0) for o in scene.objects]
    home.qpos = [*home.qpos, *[v for values in parked for v in values]]
    mocaps = 2 if scene.goal_fixture else 1
    home.mpos, home.mquat = [0.0, 0.0, -1.0] * mocaps, [1.0, 0.0, 0.0, 0.0] * mocaps
    return spec


def place(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    scene: TaskScene,
    state: TaskState,
    table_offset: float = 0.0,
) -> None:
    """Put the free object (at rest, as it lies on the table) and the goal marker (and fixture)
    where `state` says; objects on slide joints (the nail) go back to joint position 0. On a
    table `table_offset` m above the nominal one (a randomised table height, whose `state` is
    lifted with it) the goal marker lies on the moved surface."""
    for i, obj in enumerate(scene.objects):
        joint = model.joint(f"{obj.name}_joint")
        adr, dof = joint.qposadr[0], joint.dofadr[0]
        if obj.slide is not None:
            data.qpos[adr], data.qvel[dof] = 0.0, 0.0
            continue
        if i != 0:
            raise ValueError(f"{scene.name}: only the first object may be free ({obj.name} is)")
        data.qpos[adr : adr + 3] = mw_to_base(state.obj)
        data.qpos[adr + 3 : adr + 7] = obj.rest_quat
        data.qvel[dof : dof + 6] = 0
    marker = goal_marker_position(scene, state.goal) + np.array([0.0, 0.0, table_offset])
    data.mocap_pos[model.body("goal").mocapid[0]] = marker
    if scene.goal_fixture:
        data.mocap_pos[model.body("goal_fixture").mocapid[0]] = mw_to_base(state.goal)
    mujoco.mj_forward(model, data)


def object_position_mw(
    model: mujoco.MjModel, data: mujoco.MjData, scene: TaskScene, index: int = 0
) -> np.ndarray:
    """Ground truth: an object's origin in Meta-World coordinates (what Meta-World reports)."""
    return base_to_mw(data.xpos[model.body(scene.objects[index].name).id])


def task_success(
    model: mujoco.MjModel, data: mujoco.MjData, scene: TaskScene, state: TaskState
) -> tuple[bool, float]:
    """(Meta-World's success test, how far from it: metres still to go) in the current state."""
    if scene.success_joint is not None:
        travel = float(data.qpos[model.joint(scene.success_joint).qposadr[0]])
        return travel > scene.success_joint_min, max(0.0, scene.success_joint_min - travel)
    distance = float(np.linalg.norm(object_position_mw(model, data, scene) - state.goal))
    return distance <= scene.success_radius, distance
