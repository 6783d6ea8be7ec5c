"""Our UR5e model, written from Universal Robots' published DH parameters (no third-party files).

One table of numbers (this module) generates both descriptions, so their kinematics are identical
by construction: `model/ur5e.xml` (MJCF, MuJoCo) and `model/ur5e.urdf` (pinocchio), next to this
module (package data). Every number and its source is listed in `model/README.md`.

Frames. Body/link i (i = 1..6) carries joint i and its frame is DH frame i-1 rotated by theta_i
about its z axis; the fixed part of DH link i, F_i = Trans(a_i, 0, d_i) Rot_x(alpha_i), places
body i+1. The world (MuJoCo) and the URDF root are the UR controller's base frame (DH frame 0),
so model coordinates and `getActualTCPPose` coordinates are the same thing. `tool0` is DH frame 6
(the flange, z out of the tool); `tcp` is `TCP_OFFSET` further along the tool's z axis, between
the fingertips of our parallel-jaw gripper.

Regenerate the committed files with `python -m ecd_robot.robot.ur5e_description`; a test fails
when they differ from this module.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Package data: found wherever the package is installed.
MODEL_DIR = Path(__file__).resolve().parent / "model"
MJCF_PATH = MODEL_DIR / "ur5e.xml"
URDF_PATH = MODEL_DIR / "ur5e.urdf"
SCENE_PATH = MODEL_DIR / "scene.xml"

JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
LINK_NAMES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
ACTUATOR_NAMES = tuple(name.removesuffix("_joint") for name in JOINT_NAMES)
FINGER_JOINTS = ("finger_left_joint", "finger_right_joint")

# Universal Robots, "DH Parameters for calculations of kinematics and dynamics" (UR5e row).
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASS = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
LINK_COM = (  # in DH link frame i
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
BASE_MASS = 4.0  # ROS description's physical_parameters.yaml ("might be incorrect"); base is fixed

# Limits: +-2 pi on every joint, elbow +-pi (the structure blocks it beyond); 180 deg/s on every
# joint (UR5e user manual 5.8, via the ROS description's joint_limits.yaml).
JOINT_LOWER = (-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi)
JOINT_UPPER = tuple(-x for x in JOINT_LOWER)
JOINT_VELOCITY_LIMIT = (math.pi,) * 6
JOINT_TORQUE_LIMIT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)  # N m, size-3 and size-1 joints

# Joint servo (MuJoCo Menagerie's UR5e gains: kp 3500 size-3 / 3000 size-1, armature 0.1). The
# damping is on the actuator (kv, critically damped at a typical inertia) rather than the joint,
# so the driver can add velocity feed-forward the way an industrial joint controller does; the
# joint keeps a small viscous friction.
SERVO_KP = (3500.0, 3500.0, 3500.0, 3000.0, 3000.0, 3000.0)
SERVO_KV = (350.0, 350.0, 200.0, 60.0, 60.0, 40.0)
JOINT_ARMATURE = (0.1, 0.1, 0.1, 0.05, 0.05, 0.05)
JOINT_DAMPING = (2.0, 2.0, 2.0, 0.5, 0.5, 0.5)

# Our gripper (not a specific product): coupling + palm + two fingers sliding 0..40 mm each,
# the finger travel of Meta-World's Sawyer gripper.
GRIPPER_MASS = 0.8
FINGER_MASS = 0.05
FINGER_TRAVEL = 0.04
# Like an adaptive gripper's own controller (Robotiq 2F-85: speed 20-150 mm/s, force 20-235 N),
# the fingers' position target moves at a set speed; "closed" aims GRIP_OVERTRAVEL past full
# closure, and once an object stalls the fingers the target jumps there (the driver), so the
# servo (kp * overtravel > force limit) squeezes with the full grip force at once instead of a
# force that depends on the object's width.
GRIPPER_KP = 4000.0  # at least; raised with the grip force (`grip_servo_gain`)
GRIPPER_FORCE = 40.0  # N on the driven finger; the coupled pair holds an object with half each
GRIP_OVERTRAVEL = 0.02
# m along tool z from tool0 to the centre of the finger pads, 40 mm above the fingertips
TCP_OFFSET = 0.11


def grip_servo_gain(force: float) -> float:
    """The finger servo's kp for a grip force: the overtravel alone saturates it twice over."""
    return max(GRIPPER_KP, 2.0 * force / GRIP_OVERTRAVEL)


# Home: tool pointing straight down over the workspace (Menagerie's home keyframe).
HOME_Q = (-math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class Geom:
    """A primitive in a body's frame: capsule/cylinder along `fromto`, or a box at `pos`."""

    kind: str  # capsule | cylinder | box
    size: tuple[float, ...]
    fromto: tuple[float, ...] | None = None
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rgba: str = "0.7 0.72 0.75 1"


def rot_x(alpha: float) -> np.ndarray:
    c, s = math.cos(alpha), math.sin(alpha)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def link_transform(i: int) -> np.ndarray:
    """F_i: 4x4 fixed transform of DH link i (0-based), from body i's frame to DH frame i."""
    t = np.eye(4)
    t[:3, :3] = rot_x(DH_ALPHA[i])
    t[:3, 3] = (DH_A[i], 0.0, DH_D[i])
    return t


def com_in_body(i: int) -> np.ndarray:
    """Link i's centre of mass (given in DH frame i) in body i's frame."""
    return (link_transform(i) @ np.array([*LINK_COM[i], 1.0]))[:3]


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    """Solid cylinder along body x (upper arm / forearm) or z: UR gives no link inertias."""
    axial = 0.5 * mass * radius**2
    transverse = mass * (3 * radius**2 + length**2) / 12
    return axial, transverse, transverse


# Diagonal inertias about each CoM, from the link's dominant primitive (UR states the tensors are
# negligible; MuJoCo needs positive ones). Upper arm and forearm: cylinders along body x.
def link_inertia(i: int) -> tuple[float, float, float]:
    if i == 1:
        axial, tr, _ = _cylinder_inertia(LINK_MASS[1], 0.054, 0.425)
        return axial, tr, tr
    if i == 2:
        axial, tr, _ = _cylinder_inertia(LINK_MASS[2], 0.04, 0.392)
        return axial, tr, tr
    radius = 0.06 if i == 0 else 0.045
    axial, tr, _ = _cylinder_inertia(LINK_MASS[i], radius, 0.12)
    return tr, tr, axial


_JOINT_CAP = "0.35 0.55 0.8 1"  # UR's blue joint covers

# Primitives per body, in the body frame (the DH frame i-1 rotated by theta_i, z = joint axis).
# Sizes follow the arm's outline: 150 mm base, 120/90 mm joint housings, 108/80 mm tubes.
ARM_GEOMS: tuple[tuple[Geom, ...], ...] = (
    (  # shoulder: joint-1 housing up to the shoulder-lift housing (joint 2 axis = body y)
        Geom("cylinder", (0.06,), fromto=(0, 0, 0.08, 0, 0, 0.19), rgba=_JOINT_CAP),
        Geom("cylinder", (0.06,), fromto=(0, -0.07, 0.1625, 0, 0.07, 0.1625), rgba=_JOINT_CAP),
    ),
    (  # upper arm: tube along -x at the shoulder offset, elbow housing
        Geom("capsule", (0.054,), fromto=(-0.05, 0, 0.138, -0.375, 0, 0.138)),
        Geom("cylinder", (0.06,), fromto=(0, 0, 0.07, 0, 0, 0.19), rgba=_JOINT_CAP),
        Geom("cylinder", (0.05,), fromto=(-0.425, 0, 0.02, -0.425, 0, 0.17), rgba=_JOINT_CAP),
    ),
    (  # forearm: tube along -x, wrist-1 housing
        Geom("capsule", (0.04,), fromto=(-0.05, 0, 0.01, -0.35, 0, 0.01)),
        Geom("cylinder", (0.045,), fromto=(-0.3922, 0, -0.03, -0.3922, 0, 0.09), rgba=_JOINT_CAP),
    ),
    (  # wrist 1: joint-4 housing, then the joint-5 housing (its axis is body -y at z = d4)
        Geom("cylinder", (0.045,), fromto=(0, 0, -0.045, 0, 0, 0.09), rgba=_JOINT_CAP),
        Geom("cylinder", (0.045,), fromto=(0, 0.045, 0.1333, 0, -0.05, 0.1333), rgba=_JOINT_CAP),
    ),
    (  # wrist 2: the joint-6 housing (its axis is body +y at z = d5)
        Geom("cylinder", (0.045,), fromto=(0, -0.045, 0.0997, 0, 0.05, 0.0997), rgba=_JOINT_CAP),
    ),
    (  # wrist 3: the flange disc
        Geom("cylinder", (0.04,), fromto=(0, 0, 0.05, 0, 0, 0.0996), rgba="0.25 0.25 0.27 1"),
    ),
)
BASE_GEOMS = (Geom("cylinder", (0.075,), fromto=(0, 0, 0.0, 0, 0, 0.085), rgba="0.3 0.3 0.32 1"),)
GRIPPER_GEOMS = (  # in the gripper frame (= tool0): coupling, palm
    Geom("cylinder", (0.037,), fromto=(0, 0, 0.0, 0, 0, 0.02), rgba="0.15 0.15 0.15 1"),
    Geom("box", (0.045, 0.02, 0.035), pos=(0, 0, 0.055), rgba="0.15 0.15 0.15 1"),
)
FINGER_BOX = (0.006, 0.012, 0.04)  # half sizes; the finger spans z 0.07..0.15 of the gripper
FINGER_Z = 0.11
FINGER_CLOSED_X = 0.008  # fingertip inner faces touch at zero opening


GENERATED_NOTE = "<!-- Generated by ecd_robot/robot/ur5e_description.py from UR's DH table. -->"


def _fmt(values) -> str:
    return " ".join(f"{float(v):.10g}" for v in values)


def _quat_wxyz(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a proper rotation matrix (only Rot_x here)."""
    w = math.sqrt(max(0.0, 1.0 + np.trace(rotation))) / 2
    x = (rotation[2, 1] - rotation[1, 2]) / (4 * w)
    y = (rotation[0, 2] - rotation[2, 0]) / (4 * w)
    z = (rotation[1, 0] - rotation[0, 1]) / (4 * w)
    return w, x, y, z


def _mjcf_geom(geom: Geom, name: str, visual: bool, collision_class: str = "collision") -> str:
    cls = "visual" if visual else collision_class
    color = f' rgba="{geom.rgba}"' if visual else ""
    where = f'fromto="{_fmt(geom.fromto)}"' if geom.fromto else f'pos="{_fmt(geom.pos)}"'
    named = "" if visual else f' name="{name}"'
    return (
        f'<geom{named} class="{cls}" type="{geom.kind}" size="{_fmt(geom.size)}" {where}{color}/>'
    )


def _mjcf_body_geoms(
    geoms, prefix: str, indent: str, collision_class: str = "collision"
) -> list[str]:
    lines = []
    for k, geom in enumerate(geoms):
        name = f"{prefix}_collision_{k}"
        lines.append(indent + _mjcf_geom(geom, name, visual=False, collision_class=collision_class))
        lines.append(indent + _mjcf_geom(geom, "", visual=True))
    return lines


def _mjcf_gripper(indent: str) -> list[str]:
    i2 = indent + "  "
    tool = link_transform(5)
    lines = [
        f'{indent}<body name="gripper" pos="{_fmt(tool[:3, 3])}" gravcomp="1">',
        f'{i2}<site name="tool0" size="0.005" rgba="1 0 0 1"/>',
        f'{i2}<inertial pos="0 0 0.05" mass="{GRIPPER_MASS}" diaginertia="0.001 0.001 0.0008"/>',
        *_mjcf_body_geoms(GRIPPER_GEOMS, "gripper", i2),
        f'{i2}<site name="tcp" pos="0 0 {TCP_OFFSET}" size="0.006" rgba="0 1 0 1"/>',
    ]
    for side, sign, joint in (("left", 1, FINGER_JOINTS[0]), ("right", -1, FINGER_JOINTS[1])):
        box = Geom(
            "box", FINGER_BOX, pos=(sign * FINGER_CLOSED_X, 0, FINGER_Z), rgba="0.8 0.8 0.8 1"
        )
        lines += [
            f'{i2}<body name="finger_{side}" gravcomp="1">',
            f'{i2}  <joint name="{joint}" class="finger" axis="{sign} 0 0"/>',
            f'{i2}  <inertial pos="{_fmt(box.pos)}" mass="{FINGER_MASS}" '
            f'diaginertia="1e-5 1e-5 1e-5"/>',
            *_mjcf_body_geoms((box,), f"finger_{side}", i2 + "  ", collision_class="pad"),
            f"{i2}</body>",
        ]
    lines.append(f"{indent}</body>")
    return lines


def build_mjcf() -> str:
    """The UR5e + gripper MJCF (world = UR base frame)."""
    lines = [
        GENERATED_NOTE,
        '<mujoco model="ur5e">',
        '  <compiler angle="radian" autolimits="true"/>',
        # Elliptic friction cones with impratio 10 make friction stiff: with MuJoCo's default
        # (pyramidal, 1) a grasped puck crept 1 cm out of a 40 N grip in a 4 cm move. Soft
        # friction still creeps under a steady load: a hammer held 20 cm from its head turned
        # 23 degrees in a 200 N grip. The noslip pass removes that creep.
        '  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" '
        'noslip_iterations="5"/>',
        "  <default>",
        '    <default class="ur5e">',
        '      <joint axis="0 0 1" actuatorgravcomp="true"/>',
        '      <geom contype="0" conaffinity="0"/>',
        '      <default class="visual"><geom group="2" contype="0" conaffinity="0"/></default>',
        # contype 2 / conaffinity 1: the arm touches the scene (contype 1) but never itself.
        '      <default class="collision">',
        '        <geom group="3" contype="2" conaffinity="1" rgba="1 0.5 0 0.3"/>',
        # Finger pads: stiff contacts (the shortest time constant the 2 ms step allows) that win
        # the solref mix against any object's. With MuJoCo's default (0.02 s) a 100 N squeeze
        # sank the pads 13 mm into a hammer's handle. (Friction 2, Meta-World's pads', held the
        # hammer at a lower force but gripped the puck before the expert's hand was down.)
        '        <default class="pad"><geom solref="0.004 1" solmix="1000"/></default>',
        "      </default>",
        '      <default class="finger">',
        f'        <joint type="slide" range="0 {FINGER_TRAVEL}" damping="5" armature="0.01"/>',
        "      </default>",
        "    </default>",
        "  </default>",
        "  <worldbody>",
        '    <body name="base" childclass="ur5e">',
        f'      <inertial pos="0 0 0.04" mass="{BASE_MASS}" diaginertia="0.0044 0.0044 0.0072"/>',
        *_mjcf_body_geoms(BASE_GEOMS, "base", "      "),
    ]
    closers = []
    indent = "      "
    for i in range(6):
        parent = np.eye(4) if i == 0 else link_transform(i - 1)
        quat = _quat_wxyz(parent[:3, :3])
        inner = indent + "  "
        lines += [
            f'{indent}<body name="{LINK_NAMES[i]}" pos="{_fmt(parent[:3, 3])}" '
            f'quat="{_fmt(quat)}" gravcomp="1">',
            f'{inner}<inertial pos="{_fmt(com_in_body(i))}" mass="{LINK_MASS[i]}" '
            f'diaginertia="{_fmt(link_inertia(i))}"/>',
            f'{inner}<joint name="{JOINT_NAMES[i]}" '
            f'range="{_fmt((JOINT_LOWER[i], JOINT_UPPER[i]))}"'
            f' armature="{JOINT_ARMATURE[i]}" damping="{JOINT_DAMPING[i]}"/>',
            *_mjcf_body_geoms(ARM_GEOMS[i], LINK_NAMES[i], inner),
        ]
        closers.append(f"{indent}</body>")
        indent = inner
    lines += _mjcf_gripper(indent)
    lines += reversed(closers)
    lines += ["    </body>", "  </worldbody>", "  <equality>"]
    # A stiff coupling: with MuJoCo's default the undriven finger lagged 7 mm behind in a grasp.
    lines.append(
        f'    <joint joint1="{FINGER_JOINTS[1]}" joint2="{FINGER_JOINTS[0]}" solref="0.004 1"/>'
    )
    lines += ["  </equality>", "  <actuator>"]
    for i, name in enumerate(ACTUATOR_NAMES):
        lines.append(
            f'    <position name="{name}" joint="{JOINT_NAMES[i]}" kp="{SERVO_KP[i]}" '
            f'kv="{SERVO_KV[i]}" ctrlrange="{_fmt((JOINT_LOWER[i], JOINT_UPPER[i]))}" '
            f'forcerange="{_fmt((-JOINT_TORQUE_LIMIT[i], JOINT_TORQUE_LIMIT[i]))}"/>'
        )
    lines.append(
        f'    <position name="gripper" joint="{FINGER_JOINTS[0]}" '
        f'kp="{grip_servo_gain(GRIPPER_FORCE):g}" kv="40" '
        f'ctrlrange="{_fmt((-GRIP_OVERTRAVEL, FINGER_TRAVEL))}" '
        f'forcerange="{_fmt((-GRIPPER_FORCE, GRIPPER_FORCE))}"/>'
    )
    lines += ["  </actuator>", "  <keyframe>"]
    lines.append(
        f'    <key name="home" qpos="{_fmt((*HOME_Q, 0.0, 0.0))}" ctrl="{_fmt((*HOME_Q, 0.0))}"/>'
    )
    lines += ["  </keyframe>", "</mujoco>", ""]
    return "\n".join(lines)


def build_scene() -> str:
    """The arm on a table (top at z = 0, the robot's mounting plane), lit, with a floor grid."""
    return "\n".join(
        [
            "<!-- Generated by ecd_robot/robot/ur5e_description.py; do not edit. -->",
            '<mujoco model="ur5e scene">',
            '  <include file="ur5e.xml"/>',
            '  <visual><global offwidth="640" offheight="480"/></visual>',
            "  <asset>",
            '    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" '
            'rgb2="0.5 0.45 0.4" width="256" height="256"/>',
            '    <material name="table" texture="grid" texrepeat="8 8"/>',
            "  </asset>",
            "  <worldbody>",
            # Soft, shadow-free light: a shadow edge across a marker defeats its detection.
            '    <light pos="0 0 2.5" dir="0 0 -1" directional="true" castshadow="false"/>',
            '    <light pos="-0.2 1.2 1.5" dir="0 -0.6 -1" directional="true" castshadow="false" '
            'diffuse="0.3 0.3 0.3"/>',
            # A body of its own (not the world's) so that a perturbed table height moves it:
            # MuJoCo places the world body's geoms once, at compile time.
            '    <body name="table">',
            '      <geom name="table" type="plane" size="1.2 1.2 0.05" material="table"/>',
            "    </body>",
            "  </worldbody>",
            "</mujoco>",
            "",
        ]
    )


def _urdf_inertial(mass: float, com, inertia, indent: str) -> list[str]:
    ixx, iyy, izz = inertia
    return [
        f"{indent}<inertial>",
        f'{indent}  <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
        f'{indent}  <mass value="{mass}"/>',
        f'{indent}  <inertia ixx="{ixx:.10g}" ixy="0" ixz="0" iyy="{iyy:.10g}" iyz="0" '
        f'izz="{izz:.10g}"/>',
        f"{indent}</inertial>",
    ]


def build_urdf() -> str:
    """The same kinematic tree as URDF: link frames = MJCF body frames, joint axes z."""
    lines = [
        '<?xml version="1.0"?>',
        GENERATED_NOTE,
        '<robot name="ur5e">',
        '  <link name="base">',
        *_urdf_inertial(BASE_MASS, (0, 0, 0.04), (0.0044, 0.0044, 0.0072), "    "),
        "  </link>",
    ]
    parent = "base"
    for i in range(6):
        origin = np.eye(4) if i == 0 else link_transform(i - 1)
        roll = DH_ALPHA[i - 1] if i > 0 else 0.0
        lines += [
            f'  <link name="{LINK_NAMES[i]}">',
            *_urdf_inertial(LINK_MASS[i], com_in_body(i), link_inertia(i), "    "),
            "  </link>",
            f'  <joint name="{JOINT_NAMES[i]}" type="revolute">',
            f'    <parent link="{parent}"/>',
            f'    <child link="{LINK_NAMES[i]}"/>',
            f'    <origin xyz="{_fmt(origin[:3, 3])}" rpy="{_fmt((roll, 0.0, 0.0))}"/>',
            '    <axis xyz="0 0 1"/>',
            f'    <limit lower="{JOINT_LOWER[i]:.10g}" upper="{JOINT_UPPER[i]:.10g}" '
            f'effort="{JOINT_TORQUE_LIMIT[i]}" velocity="{JOINT_VELOCITY_LIMIT[i]:.10g}"/>',
            f'    <dynamics damping="{JOINT_DAMPING[i]}" friction="0"/>',
            "  </joint>",
        ]
        parent = LINK_NAMES[i]
    fixed = (("tool0", (0, 0, DH_D[5])), ("tcp", (0, 0, DH_D[5] + TCP_OFFSET)))
    for name, xyz in fixed:
        lines += [
            f'  <link name="{name}"/>',
            f'  <joint name="{name}_fixed" type="fixed">',
            f'    <parent link="{LINK_NAMES[5]}"/>',
            f'    <child link="{name}"/>',
            f'    <origin xyz="{_fmt(xyz)}" rpy="0 0 0"/>',
            "  </joint>",
        ]
    for side, sign, joint in (("left", 1, FINGER_JOINTS[0]), ("right", -1, FINGER_JOINTS[1])):
        lines += [
            f'  <link name="finger_{side}">',
            *_urdf_inertial(
                FINGER_MASS, (sign * FINGER_CLOSED_X, 0, FINGER_Z), (1e-5,) * 3, "    "
            ),
            "  </link>",
            f'  <joint name="{joint}" type="prismatic">',
            '    <parent link="tool0"/>',
            f'    <child link="finger_{side}"/>',
            '    <origin xyz="0 0 0" rpy="0 0 0"/>',
            f'    <axis xyz="{sign} 0 0"/>',
            f'    <limit lower="0" upper="{FINGER_TRAVEL}" effort="{GRIPPER_FORCE:g}" '
            'velocity="0.1"/>',
            "  </joint>",
        ]
    lines += ["</robot>", ""]
    return "\n".join(lines)


GENERATED = {MJCF_PATH: build_mjcf, URDF_PATH: build_urdf, SCENE_PATH: build_scene}


def write_all() -> None:
    MODEL_DIR.mkdir(parents=True, exist_ok=True)
    for path, build in GENERATED.items():
        path.write_text(build())


if __name__ == "__main__":
    write_all()
    print(f"wrote {', '.join(p.name for p in GENERATED)} in {MODEL_DIR}")
