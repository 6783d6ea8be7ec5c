"""UR5e forward kinematics three ways (DH formula, our MJCF in MuJoCo, our URDF in pinocchio) and
their cross-check. All poses are 4x4 homogeneous transforms in the UR base frame."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from ecd_robot.errors import EcdError
from ecd_robot.robot import ur5e_description as desc

JOINT_LOWER = np.array(desc.JOINT_LOWER)
JOINT_UPPER = np.array(desc.JOINT_UPPER)
HOME_Q = np.array(desc.HOME_Q)

# Tool pointing straight down: tool z = -base z, tool x = base x (the home keyframe's orientation).
R_TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


def tool_down(yaw: float = 0.0) -> np.ndarray:
    """Tool pointing down, turned by `yaw` about its own axis (= wrist 3 moved by +yaw)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return R_TOOL_DOWN @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ModelError(EcdError):
    """The robot model files are missing or do not load."""


def load_mujoco_model(path: Path = desc.SCENE_PATH) -> mujoco.MjModel:
    """The UR5e scene (arm, gripper, table) as a compiled MuJoCo model."""
    if not path.exists():
        raise ModelError(
            f"robot model {path} not found; regenerate it with "
            "`python -m ecd_robot.robot.ur5e_description`"
        )
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ModelError(f"robot model {path} does not load: {exc}") from exc


def load_arm_model(path: Path = desc.SCENE_PATH) -> mujoco.MjModel:
    """The scene with the fingers rigid: the six arm joints only (for IK and FK)."""
    spec = mujoco.MjSpec.from_file(str(path))
    for equality in list(spec.equalities):
        equality.delete()
    for key in list(spec.keys):
        key.delete()
    spec.actuator("gripper").delete()
    for name in desc.FINGER_JOINTS:
        spec.joint(name).delete()
    return spec.compile()


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Pose of tool0 (DH frame 6) from the standard DH formula."""
    t = np.eye(4)
    for i in range(6):
        c, s = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(desc.DH_ALPHA[i]), math.sin(desc.DH_ALPHA[i])
        a, d = desc.DH_A[i], desc.DH_D[i]
        t = t @ np.array(
            [[c, -s * ca, s * sa, a * c], [s, c * ca, -c * sa, a * s], [0, sa, ca, d], [0, 0, 0, 1]]
        )
    return t


# Per joint (cos alpha, sin alpha, a, d): what `dh_tcp_position` composes with the joint angle.
_DH_CONSTANTS = tuple(
    (math.cos(al), math.sin(al), a, d)
    for al, a, d in zip(desc.DH_ALPHA, desc.DH_A, desc.DH_D, strict=True)
)


def dh_tcp_position(q: np.ndarray) -> np.ndarray:
    """The TCP position of `tcp_from_tool0(dh_forward(q))`, in scalar arithmetic: the safety
    layer needs it on every 500 Hz cycle, where 4x4 array products cost 4x as much."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0
    px = py = pz = 0.0
    for angle, (ca, sa, a, d) in zip(q, _DH_CONSTANTS, strict=True):
        c, s = math.cos(angle), math.sin(angle)
        # Joint frame = Rz(angle) Tz(d) Tx(a) Rx(alpha): translation (a c, a s, d) and the
        # rotation's columns (c, s, 0), (-s ca, c ca, sa), (s sa, -c sa, ca).
        tx, ty = a * c, a * s
        px += r00 * tx + r01 * ty + r02 * d
        py += r10 * tx + r11 * ty + r12 * d
        pz += r20 * tx + r21 * ty + r22 * d
        m01, m11, m02, m12 = -s * ca, c * ca, s * sa, -c * sa
        r00, r01, r02 = (
            r00 * c + r01 * s,
            r00 * m01 + r01 * m11 + r02 * sa,
            r00 * m02 + r01 * m12 + r02 * ca,
        )
        r10, r11, r12 = (
            r10 * c + r11 * s,
            r10 * m01 + r11 * m11 + r12 * sa,
            r10 * m02 + r11 * m12 + r12 * ca,
        )
        r20, r21, r22 = (
            r20 * c + r21 * s,
            r20 * m01 + r21 * m11 + r22 * sa,
            r20 * m02 + r21 * m12 + r22 * ca,
        )
    offset = desc.TCP_OFFSET  # along tool0's z axis
    return np.array([px + offset * r02, py + offset * r12, pz + offset * r22])


def tcp_from_tool0(t_base_tool0: np.ndarray) -> np.ndarray:
    """The TCP is TCP_OFFSET along tool0's z axis."""
    t = t_base_tool0.copy()
    t[:3, 3] += desc.TCP_OFFSET * t_base_tool0[:3, 2]
    return t


class MujocoKinematics:
    """FK of our MJCF: sets the arm joints of a private MjData and reads the sites."""

    def __init__(self, model: mujoco.MjModel | None = None) -> None:
        self.model = model if model is not None else load_mujoco_model()
        self.data = mujoco.MjData(self.model)
        self.qpos_adr = np.array([self.model.joint(n).qposadr[0] for n in desc.JOINT_NAMES])
        self._tool0 = self.model.site("tool0").id
        self._tcp = self.model.site("tcp").id

    def _site_pose(self, site: int) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        t[:3, 3] = self.data.site_xpos[site]
        return t

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T_base_tool0, T_base_tcp) for arm joints q."""
        self.data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, self.data)
        return self._site_pose(self._tool0), self._site_pose(self._tcp)


class PinocchioKinematics:
    """FK of our URDF through pinocchio."""

    def __init__(self, urdf: Path = desc.URDF_PATH) -> None:
        import pinocchio

        self._pin = pinocchio
        self.model = pinocchio.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self._tool0 = self.model.getFrameId("tool0")
        self._tcp = self.model.getFrameId("tcp")
        self._q_index = np.array(
            [self.model.idx_qs[self.model.getJointId(n)] for n in desc.JOINT_NAMES]
        )

    def forward(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        full = self._pin.neutral(self.model)
        full[self._q_index] = q
        self._pin.framesForwardKinematics(self.model, self.data, full)
        return (
            self.data.oMf[self._tool0].homogeneous.copy(),
            self.data.oMf[self._tcp].homogeneous.copy(),
        )


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle of the rotation taking r_a to r_b, in degrees."""
    cos = (np.trace(r_a.T @ r_b) - 1.0) / 2.0
    return math.degrees(math.acos(float(np.clip(cos, -1.0, 1.0))))


@dataclass(frozen=True)
class CrossCheck:
    """Worst disagreement between the FK implementations over `samples` configurations."""

    samples: int
    max_position_mm: dict[str, float]
    max_rotation_deg: dict[str, float]

    def within(self, position_mm: float = 0.1, rotation_deg: float = 0.01) -> bool:
        return max(self.max_position_mm.values()) <= position_mm and (
            max(self.max_rotation_deg.values()) <= rotation_deg
        )


def random_configurations(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(JOINT_LOWER, JOINT_UPPER, size=(n, 6))


def cross_check(samples: int = 1000, seed: int = 0) -> CrossCheck:
    """Compare DH, MJCF and URDF FK of tool0 and the TCP over random joint configurations."""
    mj, pin = MujocoKinematics(), PinocchioKinematics()
    pos = {"mjcf_vs_dh": 0.0, "urdf_vs_dh": 0.0, "mjcf_vs_urdf_tcp": 0.0}
    rot = dict.fromkeys(pos, 0.0)
    for q in random_configurations(samples, seed):
        t_dh = dh_forward(q)
        mj_tool, mj_tcp = mj.forward(q)
        pin_tool, pin_tcp = pin.forward(q)
        pairs = {
            "mjcf_vs_dh": (mj_tool, t_dh),
            "urdf_vs_dh": (pin_tool, t_dh),
            "mjcf_vs_urdf_tcp": (mj_tcp, pin_tcp),
        }
        for key, (a, b) in pairs.items():
            pos[key] = max(pos[key], 1000 * float(np.linalg.norm(a[:3, 3] - b[:3, 3])))
            rot[key] = max(rot[key], rotation_angle_deg(a[:3, :3], b[:3, :3]))
    return CrossCheck(samples, pos, rot)
