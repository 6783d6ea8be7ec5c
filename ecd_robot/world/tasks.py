"""The task world of the UR5e experiments, without MuJoCo: each Table IV task's objects, their
Meta-World placement ranges and success radius, the goal marker and fixtures, and the camera
rig that watches them. `sim.scenes` builds these in MuJoCo; the real arm reads the same table.

Each task keeps Meta-World v3's object dimensions, masses, placement ranges (sampled as Continual
World does, a fresh seeded configuration per reset) and success test: push-v3, push-wall-v3,
shelf-place-v3 and hammer-v3, and push-back-v3 (CW10's; the same puck, not in the paper's Table
IV) (`SceneError` lists them). The objects are in `world.objects`.

Where a Meta-World fixture moves with the goal (the shelf), it is a box placed with the goal at
every reset. The goal's marker always lies on the table, at a fixed offset from the goal point:
under it (push), or in front of the shelf where the camera sees it (shelf-place).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ecd_robot.errors import UnknownNameError
from ecd_robot.world.calibration_files import calibration_file, calibration_output
from ecd_robot.world.frames import mw_to_base
from ecd_robot.world.markers import marker_side
from ecd_robot.world.objects import (
    FACE_QUAT,
    STICKER_THICKNESS,
    SceneObject,
    block,
    hammer,
    nail,
    puck,
    quat_matrix,
)

IMAGE_WIDTH, IMAGE_HEIGHT = 640, 480


@dataclass(frozen=True)
class CameraRig:
    """A static camera's mount: where it is, what it looks at, its vertical field of view. Each
    rig has its own calibration file, `<name>.yaml` (`world.calibration_files` says where); a
    calibration made for another rig is stale (its description differs)."""

    name: str
    pos: tuple[float, float, float]
    target: tuple[float, float, float]
    fovy_deg: float

    def describe(self) -> str:
        pos, target = np.round(self.pos, 4).tolist(), np.round(self.target, 4).tolist()
        return f"sim {self.name} at {pos} looking at {target}, fovy {self.fovy_deg}"

    @property
    def calibration_path(self) -> Path:
        """The calibration a deployment reads (`world.calibration_files`)."""
        return calibration_file(self.name)

    @property
    def calibration_output(self) -> Path:
        """Where `ecd calibrate` saves this rig's calibration by default."""
        return calibration_output(self.name)


# Opposite the arm on Meta-World's +x side, high enough to keep a block lifted into the shelf
# (0.3 m) in view, close enough (0.7 m) that the 28 mm markers on the puck and the block span
# about 25 px. (The first rig, 0.38 m up and 0.34 m away, lost the lifted block and the shelf.)
TABLE_CAMERA = CameraRig("scene_camera", (-0.15, 1.0, 0.55), (-0.15, 0.46, 0.12), 40.0)
# Hammer: higher and steeper, to see the hammer's head (0.16 m nearer the camera than its
# handle) and the nail in front of its box. Too far for the puck's markers (lost in half the
# scenes), fine for the hammer's larger ones and the nail's, which is nearer. Centred on the
# middle of what it must see, from the head at the hammer's range corner (Meta-World x 0.26,
# y 0.4, lifted 0.1 m) to the goal marker on the nail box: every head marker's centre stays
# 46 px or more inside the frame (the first hammer rig, aimed 7 cm to the side, put the head
# at the frame's edge in a tenth of the scenes and lost it when lifted).
HAMMER_CAMERA = CameraRig("hammer_camera", (-0.08, 1.0, 0.70), (-0.08, 0.50, 0.06), 42.0)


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
    # Success by a joint instead (hammer: the nail's slide joint beyond this many metres).
    success_joint: str | None = None
    success_joint_min: float = 0.0
    goal_marker_id: int = 0
    goal_plate: float = 0.08  # on the table, seen at a grazing angle: larger than the objects'
    statics: tuple[StaticBox, ...] = field(default_factory=tuple)
    # Boxes that move with the goal (pos_mw relative to the goal point), e.g. the shelf.
    goal_fixture: tuple[StaticBox, ...] = field(default_factory=tuple)
    # The goal marker's centre relative to the goal point (Meta-World axes): what the
    # observation subtracts. The marker lies flat on a surface at `goal_marker_surface_z` (the
    # table, or the nail box's top); its offset's z is the nominal height of that surface below
    # or above the goal (the shelf's goal is 0.3 m above the table).
    goal_marker_offset_mw: tuple[float, float, float] = (0.0, 0.0, 0.0)
    goal_marker_surface_z: float = 0.0
    goal_surface_z: float = 0.0  # Meta-World z of what an object at the goal rests on
    camera: CameraRig = TABLE_CAMERA
    # The gripper's force setting for this task's object (N on the driven finger, half of it on
    # each side of the object); None: the gripper's default (`GRIPPER_FORCE`). A real gripper
    # is set per object the same way.
    grip_force: float | None = None
    # Where Meta-World's hand point lies on our gripper for this task: this far above the TCP
    # (the tool points down in every task); the policy sees the hand there. 0: at the TCP.
    hand_above_tcp: float = 0.0
    # Meta-World's `hand_init_pos`: every training episode starts with the hand here, so every
    # deployment episode moves it here first (policies never saw the UR5e's home pose).
    hand_start_mw: tuple[float, float, float] = (0.0, 0.6, 0.2)

    def start_tcp_base(self) -> np.ndarray:
        """Where the TCP goes before a policy runs: the hand at Meta-World's start point."""
        hand = np.asarray(self.hand_start_mw, float) - np.array([0.0, 0.0, self.hand_above_tcp])
        return mw_to_base(hand)

    def marker_sides(self) -> dict[int, float]:
        """Every marker's black-square side (m), goal included: what the detector looks for."""
        sides = {m.marker_id: marker_side(m.plate) for obj in self.objects for m in obj.markers}
        sides[self.goal_marker_id] = marker_side(self.goal_plate)
        return sides

    def marker_normals(self) -> dict[int, np.ndarray]:
        """Every marker's nominal normal in the base frame (objects upright as placed): what
        resolves a marker's two-fold pose ambiguity."""
        normals = {
            m.marker_id: quat_matrix(FACE_QUAT[m.face])[:, 2]
            for obj in self.objects
            for m in obj.markers
        }
        normals[self.goal_marker_id] = np.array([0.0, 0.0, 1.0])  # it lies flat
        return normals


def _nail_box() -> tuple[StaticBox, ...]:
    """Meta-World's nail box (objects/assets/hammerblock.xml) at (0.24, 0.85, 0): two blocks
    with the nail's slot between two bars."""
    box = (
        (0.0, 0.0, 0.172, (0.1, 0.1, 0.048)),
        (0.058, 0.0, 0.11, (0.042, 0.1, 0.014)),
        (-0.058, 0.0, 0.11, (0.042, 0.1, 0.014)),
        (0.0, 0.0, 0.048, (0.1, 0.1, 0.048)),
    )
    grey = (0.45, 0.45, 0.5, 1.0)
    return tuple(
        StaticBox(f"nail_box_{i}", half, (0.24 + x, 0.85 + y, z), grey)
        for i, (x, y, z, half) in enumerate(box)
    )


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


# The puck's grip: Meta-World's push expert closes with the hand about 4 cm above the puck's
# centre, so our pads hold only its upper half, then drags it at full speed while still
# descending. With the default 40 N the puck slid out between the fingers and a finger then met
# it at 162-189 N, a protective stop (push seeds 9009 at 474e164 and 10012 at e719e77, traced in
# results/deploy-sim/README.md). 80 N holds it: both seeds and 30 of 30 on each of push's and
# push-wall's 10000-10029 blocks.
PUCK_GRIP_FORCE = 80.0

TASKS: dict[str, TaskScene] = {
    "push-v3": TaskScene(
        "push-v3", (puck(),), (-0.1, 0.6, 0.02), (0.1, 0.7, 0.02), (-0.1, 0.8, 0.01),
        (0.1, 0.9, 0.02), success_radius=0.05, grip_force=PUCK_GRIP_FORCE,
    ),
    # CW10's push-back: the puck starts far (Meta-World y 0.8-0.85) and is pulled back to a goal
    # near the arm; the table rig frames both ends (tests/test_sim_perception.py).
    "push-back-v3": TaskScene(
        "push-back-v3", (puck(),), (-0.1, 0.8, 0.02), (0.1, 0.85, 0.02), (-0.1, 0.6, 0.0199),
        (0.1, 0.7, 0.0201), success_radius=0.07, grip_force=PUCK_GRIP_FORCE,
    ),
    "push-wall-v3": TaskScene(
        "push-wall-v3", (puck(),), (-0.05, 0.6, 0.015), (0.05, 0.65, 0.015), (-0.05, 0.85, 0.01),
        (0.05, 0.9, 0.02), success_radius=0.07,
        statics=(StaticBox("wall", (0.12, 0.01, 0.06), (0.1, 0.75, 0.06)),),
        grip_force=PUCK_GRIP_FORCE,
    ),
    "shelf-place-v3": TaskScene(
        "shelf-place-v3", (block(),), (-0.1, 0.5, 0.019), (0.1, 0.6, 0.021), (-0.1, 0.8, 0.299),
        (0.1, 0.9, 0.301), success_radius=0.07, min_goal_distance=0.1, goal_fixture=_shelf(),
        goal_marker_offset_mw=(0.0, -0.16, -0.3), goal_surface_z=0.25,
    ),
    # The goal is fixed (Meta-World's goal site, on the nail box's front); success is the nail
    # driven in by more than 9 cm. Its marker lies on the box's top. Two settings of the grasp
    # (traced in results/deploy-sim/README.md):
    # - grip force: the 1.1 kg hammer is held 20 cm from its head (2 N m about the fingers'
    #   closing axis); the default 20 N squeeze let it turn in the grip, 200 N (a 2F-85 gives
    #   20-235 N) holds it. (An earlier version measured a 100 N grip pressing the puck into the
    #   table past the 150 N stop; the puck's 80 N, `PUCK_GRIP_FORCE`, was measured without one.)
    # - hand point 8 mm above the TCP: Meta-World's expert stops its descent 5 cm above its grasp
    #   target and relies on the Sawyer closing about 11 mm lower still (its pads reach 45 mm
    #   below its hand point; its hand overshoots the mocap target by 6 mm). Our arm tracks its
    #   goal within 1 mm and our pads end 40 mm below the TCP, so our fingers closed at the
    #   handle's axis and pushed it away. For the puck the same offset kept the expert's hand
    #   "too high" at the workspace floor, so the other tasks keep the hand at the TCP.
    "hammer-v3": TaskScene(
        "hammer-v3", (hammer(), nail()), (-0.1, 0.4, 0.0), (0.1, 0.5, 0.0), (0.24, 0.74, 0.11),
        (0.24, 0.74, 0.11), success_radius=0.0, min_goal_distance=0.0,
        success_joint="nail_joint", success_joint_min=0.09, statics=_nail_box(),
        goal_marker_offset_mw=(0.0, 0.11, 0.11), goal_marker_surface_z=0.22, goal_plate=0.07,
        camera=HAMMER_CAMERA, grip_force=400.0, hand_above_tcp=0.008,
        hand_start_mw=(0.0, 0.4, 0.2),
    ),
}  # fmt: skip


class SceneError(UnknownNameError):
    pass


def task_scene(name: str) -> TaskScene:
    if name not in TASKS:
        raise SceneError("UR5e scene task", name, sorted(TASKS))
    return TASKS[name]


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
    obj[2] = scene.objects[0].resting_z  # resting on the table
    return TaskState(obj, goal)


def goal_marker_position(scene: TaskScene, goal_mw: np.ndarray) -> np.ndarray:
    """Base-frame centre of the goal marker, lying flat on its surface, for a goal point."""
    marker = mw_to_base(np.asarray(goal_mw, float) + np.array(scene.goal_marker_offset_mw))
    marker[2] = scene.goal_marker_surface_z + STICKER_THICKNESS / 2
    return marker


def success(scene: TaskScene, obj_mw: np.ndarray, goal_mw: np.ndarray) -> bool:
    """Meta-World's test for push / push-wall / shelf-place: object within the goal's radius."""
    return float(np.linalg.norm(obj_mw - goal_mw)) <= scene.success_radius
