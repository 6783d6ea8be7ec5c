"""UR5e task scenes: our arm on its table, a Meta-World task's objects mapped into the robot's
frame through `frames.t_base_mw`, ArUco marker plates on the objects and the goal, and a static
640x480 RGB camera. Composed with MjSpec at build time.

Each task keeps Meta-World v3's object dimensions, masses, placement ranges (sampled as Continual
World does, a fresh seeded configuration per reset) and success test. Tasks so far: push-v3,
push-wall-v3 and shelf-place-v3; hammer-v3 is not built yet (`SceneError` lists what is).

Where a Meta-World fixture moves with the goal (the shelf), it is a mocap body placed with the
goal at every reset. The goal's marker always lies on the table, at a fixed offset from the
goal point: under it (push), or in front of the shelf where the camera sees it (shelf-place).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ecd_robot.errors import UnknownNameError
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.sim.frames import base_to_mw, mw_to_base, vector_mw_to_base
from ecd_robot.sim.markers import add_marker_material, marker_side

IMAGE_WIDTH, IMAGE_HEIGHT = 640, 480
CAMERA_FOVY_DEG = 40.0
# Opposite the arm on Meta-World's +x side, high enough to keep a block lifted into the shelf
# (0.3 m) in view and far enough that the shelf and the hammer's nail box stay inside the frame
# (the first rig, at 0.38 m and 0.34 m away, lost both).
CAMERA_POS = np.array([-0.15, 1.0, 0.55])
CAMERA_TARGET = np.array([-0.15, 0.46, 0.12])


def camera_rig() -> str:
    """How the scene camera is mounted, in words: a calibration made for another rig is stale."""
    pos, target = np.round(CAMERA_POS, 4).tolist(), np.round(CAMERA_TARGET, 4).tolist()
    return f"sim scene_camera at {pos} looking at {target}, fovy {CAMERA_FOVY_DEG}"


STICKER_THICKNESS = 0.0005  # m: a printed marker stuck on a face
QUAT_RZ_90 = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # Meta-World x -> base y


@dataclass(frozen=True)
class MarkerMount:
    """A square marker plate stuck on a face: "top" (+z) or "front" (+y, toward the camera)."""

    marker_id: int
    face: str
    plate: float  # side (m) of the plate; the black square is 6/8 of it


@dataclass(frozen=True)
class SceneObject:
    """A free object as in Meta-World (half sizes as MuJoCo's), with marker plates on it. More
    than one marker keeps it visible while the gripper covers its top."""

    name: str
    shape: str  # "cylinder" (size: radius, half height) or "box" (half sizes)
    size: tuple[float, ...]
    mass: float
    markers: tuple[MarkerMount, ...]
    friction: tuple[float, float, float] = (1.0, 0.1, 0.002)
    rgba: tuple[float, float, float, float] = (0.8, 0.2, 0.2, 1.0)
    # Contact softness: None keeps MuJoCo's default, whose stiffness scales with the mass, so
    # a light object sinks into the fingers; Meta-World stiffens its 10 g block the same way.
    solref: tuple[float, float] | None = None
    solimp: tuple[float, float, float] | None = None

    @property
    def half_height(self) -> float:
        return self.size[1] if self.shape == "cylinder" else self.size[2]

    def face_depth(self, face: str) -> float:
        """Distance from the object's centre to the face's outer plane (sticker included)."""
        if face == "top":
            return self.half_height + STICKER_THICKNESS
        return (self.size[0] if self.shape == "cylinder" else self.size[1]) + STICKER_THICKNESS


@dataclass(frozen=True)
class StaticBox:
    name: str
    half_size: tuple[float, float, float]
    pos_mw: tuple[float, float, float]
    rgba: tuple[float, float, float, float] = (0.6, 0.35, 0.25, 1.0)


@dataclass(frozen=True)
class TaskScene:
    """One Table IV task: objects, ranges (Meta-World coordinates) and its success radius."""

    name: str
    objects: tuple[SceneObject, ...]
    obj_low: tuple[float, float, float]
    obj_high: tuple[float, float, float]
    goal_low: tuple[float, float, float]
    goal_high: tuple[float, float, float]
    success_radius: float  # obj-to-goal distance that counts as success (Meta-World's)
    min_goal_distance: float = 0.15  # Meta-World resamples until goal and object are this far
    goal_marker_id: int = 0
    goal_plate: float = 0.08  # on the table, seen at a grazing angle: larger than the objects'
    statics: tuple[StaticBox, ...] = field(default_factory=tuple)
    # Boxes that move with the goal (pos_mw relative to the goal point), e.g. the shelf.
    goal_fixture: tuple[StaticBox, ...] = field(default_factory=tuple)
    # The goal marker's centre relative to the goal point (Meta-World axes). The marker always
    # lies on the table: z is what the observation adds back (the shelf's goal is 0.3 m up).
    goal_marker_offset_mw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal_surface_z: float = 0.0  # Meta-World z of what an object at the goal rests on

    def marker_sides(self) -> dict[int, float]:
        """Every marker's black-square side (m), goal included: what the detector looks for."""
        sides = {m.marker_id: marker_side(m.plate) for obj in self.objects for m in obj.markers}
        sides[self.goal_marker_id] = marker_side(self.goal_plate)
        return sides

    def marker_normals(self) -> dict[int, np.ndarray]:
        """Every marker's nominal normal in the base frame (objects upright as placed): what
        resolves a marker's two-fold pose ambiguity."""
        face_normal = {"top": np.array([0.0, 0.0, 1.0]), "front": np.array([0.0, 1.0, 0.0])}
        normals = {m.marker_id: face_normal[m.face] for obj in self.objects for m in obj.markers}
        normals[self.goal_marker_id] = face_normal["top"]  # it lies on the table
        return normals


PUCK = SceneObject(
    "obj", "cylinder", (0.02, 0.02), 0.75,
    markers=(MarkerMount(1, "top", 0.038), MarkerMount(2, "front", 0.036)),
)  # fmt: skip

BLOCK = SceneObject(
    "obj", "box", (0.02, 0.02, 0.02), 0.01, friction=(2.0, 0.1, 0.002), rgba=(0.1, 0.2, 0.9, 1),
    markers=(MarkerMount(1, "top", 0.038), MarkerMount(2, "front", 0.036)),
    solref=(0.01, 1.0), solimp=(0.99, 0.99, 0.01),
)  # fmt: skip


def _shelf() -> tuple[StaticBox, ...]:
    """Meta-World's shelf (objects/assets/shelf.xml) relative to the goal point, which is 0.3 m
    above the shelf's origin. Two changes, both for the UR5e's sake: the side walls are open
    frames (posts at their front and back edges), since solid ones hid the block from the
    camera once it was on the board; and above the board there is only the back wall, since the
    UR5e's wrist rides about 0.3 m above the TCP and 0.18 m to its side, where the roof and the
    side walls' upper halves were (its wrist_1 link hit them in every trial)."""
    wood = (0.55, 0.4, 0.25, 1.0)
    boxes = [
        ("shelf_board", (0.1, 0.095, 0.01), (0.0, -0.015, 0.24)),
        ("shelf_low_board", (0.1, 0.095, 0.01), (0.0, -0.015, 0.05)),
        ("shelf_back", (0.1, 0.01, 0.32), (0.0, 0.09, 0.32)),
        ("shelf_foot", (0.1, 0.088, 0.021), (0.0, -0.008, 0.021)),
    ]
    boxes += [
        (f"shelf_post_{i}", (0.01, 0.01, 0.125), (x, y, 0.125))
        for i, (x, y) in enumerate(((-0.11, -0.09), (0.11, -0.09), (-0.11, 0.09), (0.11, 0.09)))
    ]
    return tuple(
        StaticBox(name, half, (pos[0], pos[1], pos[2] - 0.3), wood) for name, half, pos in boxes
    )


TASKS: dict[str, TaskScene] = {
    "push-v3": TaskScene(
        "push-v3", (PUCK,), (-0.1, 0.6, 0.02), (0.1, 0.7, 0.02), (-0.1, 0.8, 0.01),
        (0.1, 0.9, 0.02), success_radius=0.05,
    ),
    "push-wall-v3": TaskScene(
        "push-wall-v3", (PUCK,), (-0.05, 0.6, 0.015), (0.05, 0.65, 0.015), (-0.05, 0.85, 0.01),
        (0.05, 0.9, 0.02), success_radius=0.07,
        statics=(StaticBox("wall", (0.12, 0.01, 0.06), (0.1, 0.75, 0.06)),),
    ),
    "shelf-place-v3": TaskScene(
        "shelf-place-v3", (BLOCK,), (-0.1, 0.5, 0.019), (0.1, 0.6, 0.021), (-0.1, 0.8, 0.299),
        (0.1, 0.9, 0.301), success_radius=0.07, min_goal_distance=0.1, goal_fixture=_shelf(),
        goal_marker_offset_mw=(0.0, -0.16, -0.3), goal_surface_z=0.25,
    ),
}  # fmt: skip


class SceneError(UnknownNameError):
    pass


def task_scene(name: str) -> TaskScene:
    if name not in TASKS:
        raise SceneError("UR5e scene task", name, sorted(TASKS))
    return TASKS[name]


def _look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """wxyz of a MuJoCo camera at pos looking at target (camera -z forward, +y up)."""
    back = (pos - target) / np.linalg.norm(pos - target)
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([right, up, back]).ravel())
    return quat


def _add_object(spec: mujoco.MjSpec, obj: SceneObject) -> None:
    body = spec.worldbody.add_body(name=obj.name, pos=[0, 0, 1])
    body.add_freejoint(name=f"{obj.name}_joint")
    kind = mujoco.mjtGeom.mjGEOM_CYLINDER if obj.shape == "cylinder" else mujoco.mjtGeom.mjGEOM_BOX
    size = [*obj.size, 0.0][:3]
    geom = body.add_geom(
        name=f"{obj.name}_geom", type=kind, size=size, mass=obj.mass, friction=list(obj.friction),
        rgba=list(obj.rgba), condim=4,
    )  # fmt: skip
    if obj.solref is not None:
        geom.solref = list(obj.solref)
    if obj.solimp is not None:
        geom.solimp = [*obj.solimp, 0.5, 2.0]
    for mount in obj.markers:
        centre = obj.face_depth(mount.face) - STICKER_THICKNESS / 2
        # A thin box whose +z face carries the marker (the face MuJoCo shows unmirrored).
        pos, quat = (
            ([0, 0, centre], [1, 0, 0, 0])
            if mount.face == "top"
            else ([0, centre, 0], [math.cos(math.pi / 4), -math.sin(math.pi / 4), 0, 0])
        )
        body.add_geom(
            name=f"{obj.name}_marker_{mount.marker_id}", type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[mount.plate / 2, mount.plate / 2, STICKER_THICKNESS / 2], pos=pos, quat=quat,
            material=add_marker_material(spec, mount.marker_id), contype=0, conaffinity=0,
            mass=1e-4,
        )  # fmt: skip


def build_scene(task: str) -> mujoco.MjModel:
    """Our UR5e scene plus `task`'s objects, goal marker and camera, compiled."""
    return scene_spec(task).compile()


def scene_spec(task: str) -> mujoco.MjSpec:
    """The task scene as an MjSpec, for callers that add to it (e.g. a calibration board)."""
    scene = task_scene(task)
    spec = mujoco.MjSpec.from_file(str(desc.SCENE_PATH))
    spec.modelname = f"ur5e {task}"
    for obj in scene.objects:
        _add_object(spec, obj)
    goal = spec.worldbody.add_body(name="goal", mocap=True, pos=[0, 0, -1])
    goal.add_geom(
        name="goal_marker", type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[scene.goal_plate / 2, scene.goal_plate / 2, STICKER_THICKNESS / 2],
        material=add_marker_material(spec, scene.goal_marker_id), contype=0, conaffinity=0,
    )  # fmt: skip
    for box in scene.statics:
        spec.worldbody.add_geom(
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
    spec.worldbody.add_camera(
        name="scene_camera", pos=list(CAMERA_POS),
        quat=list(_look_at_quat(CAMERA_POS, CAMERA_TARGET)),
        fovy=CAMERA_FOVY_DEG,
    )  # fmt: skip
    spec.visual.global_.offwidth, spec.visual.global_.offheight = IMAGE_WIDTH, IMAGE_HEIGHT
    home = spec.key("home")  # extend the arm's keyframe: objects parked, goal marker hidden
    home.qpos = [*home.qpos, *[v for _ in scene.objects for v in (0.0, 0.0, 1.0, 1, 0, 0, 0)]]
    mocaps = 2 if scene.goal_fixture else 1
    home.mpos, home.mquat = [0.0, 0.0, -1.0] * mocaps, [1.0, 0.0, 0.0, 0.0] * mocaps
    return spec


@dataclass
class TaskState:
    """A sampled initial configuration (Meta-World coordinates)."""

    obj: np.ndarray
    goal: np.ndarray


def sample_task_state(scene: TaskScene, rng: np.random.Generator) -> TaskState:
    """Object and goal positions as Meta-World samples them: uniform, goal far enough away."""
    while True:
        obj = rng.uniform(scene.obj_low, scene.obj_high)
        goal = rng.uniform(scene.goal_low, scene.goal_high)
        if np.linalg.norm(goal[:2] - obj[:2]) >= scene.min_goal_distance:
            break
    obj[2] = scene.objects[0].half_height  # resting on the table
    return TaskState(obj, goal)


def place(model: mujoco.MjModel, data: mujoco.MjData, scene: TaskScene, state: TaskState) -> None:
    """Put the object (upright, at rest) and the goal marker where `state` says."""
    joint = model.joint(f"{scene.objects[0].name}_joint")
    adr, dof = joint.qposadr[0], joint.dofadr[0]
    data.qpos[adr : adr + 3] = mw_to_base(state.obj)
    data.qpos[adr + 3 : adr + 7] = (1, 0, 0, 0)
    data.qvel[dof : dof + 6] = 0
    data.mocap_pos[model.body("goal").mocapid[0]] = goal_marker_position(scene, state.goal)
    if scene.goal_fixture:
        data.mocap_pos[model.body("goal_fixture").mocapid[0]] = mw_to_base(state.goal)
    mujoco.mj_forward(model, data)


def goal_marker_position(scene: TaskScene, goal_mw: np.ndarray) -> np.ndarray:
    """Base-frame centre of the goal marker (on the table) for a goal point."""
    marker = mw_to_base(np.asarray(goal_mw, float) + np.array(scene.goal_marker_offset_mw))
    marker[2] = STICKER_THICKNESS / 2
    return marker


def object_position_mw(model: mujoco.MjModel, data: mujoco.MjData, scene: TaskScene) -> np.ndarray:
    """Ground truth: object 1's centre of mass in Meta-World coordinates."""
    return base_to_mw(data.xipos[model.body(scene.objects[0].name).id])


def success(scene: TaskScene, obj_mw: np.ndarray, goal_mw: np.ndarray) -> bool:
    """Meta-World's test for push / push-wall: object within the radius of the goal."""
    return float(np.linalg.norm(obj_mw - goal_mw)) <= scene.success_radius
