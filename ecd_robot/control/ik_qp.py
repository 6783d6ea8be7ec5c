"""The IK step's quadratic program, assembled in one pass and solved by daqp directly.

mink defines the problem (`ik.TcpIk` builds a FrameTask, a PostureTask and the configuration,
velocity and collision-avoidance limits); this module reads those objects' parameters and
builds the same objective and feasible set that `mink.build_ik` would, without its general
machinery: per step mink makes dozens of small SE(3) objects and matrices and goes through
qpsolvers, and that overhead, not the arithmetic, was the cost (the IK was 40% of a policy
step of the UR5e environment: ~330 us a solve on its own, ~140 us with this module; measured
on the 2-core CPU box, 2026-12-18). `tests/test_ik.py` holds the two to the same H, c, bounds
and step.

Two differences of form, not of content:
- The configuration and velocity limits are both bounds on each joint's step, so they are given
  to daqp as one pair of simple bounds (the tighter of the two on each side) instead of 24 rows.
- Collision pairs farther apart than the detection distance are left out instead of sent as
  rows with an infinite bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import daqp
import mink
import mujoco
import numpy as np

from ecd_robot.errors import ConfigError

# daqp's "no bound" (what qpsolvers passes for a missing lower bound)
_UNBOUNDED = 1e30


@dataclass(frozen=True)
class IkQp:
    """min 1/2 dq'H dq + c'dq  s.t.  lower <= dq <= upper,  G dq <= h."""

    H: np.ndarray
    c: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    G: np.ndarray
    h: np.ndarray


class TcpIkQp:
    """Builds and solves one IK step's QP for a site frame task plus a posture task."""

    def __init__(
        self,
        model: mujoco.MjModel,
        frame_task: mink.FrameTask,
        posture_task: mink.PostureTask,
        configuration_limit: mink.ConfigurationLimit,
        velocity_limit: mink.VelocityLimit,
        collision_limit: mink.CollisionAvoidanceLimit,
        damping: float,
    ) -> None:
        if frame_task.frame_type != "site":
            raise ConfigError(f"the IK QP needs a site frame task, got {frame_task.frame_type}")
        hinge = mujoco.mjtJoint.mjJNT_HINGE
        if model.nq != model.nv or any(model.jnt_type[j] != hinge for j in range(model.njnt)):
            raise ConfigError("the IK QP handles hinge joints only (the UR5e arm model)")
        self.model = model
        self._site = model.site(frame_task.frame_name).id
        self._frame_cost = np.asarray(frame_task.cost, dtype=float)
        self._frame_gain, self._frame_lm = float(frame_task.gain), float(frame_task.lm_damping)
        self._posture = posture_task
        self._posture_cost = np.asarray(posture_task.cost, dtype=float)
        self._posture_gain = float(posture_task.gain)
        self._posture_lm = float(posture_task.lm_damping)
        self._damping = float(damping)
        nv = model.nv
        for limit in (configuration_limit, velocity_limit):
            if limit.indices.tolist() != list(range(nv)):
                raise ConfigError(f"the IK QP needs {type(limit).__name__} on every joint")
        self._lower, self._upper = configuration_limit.lower, configuration_limit.upper
        self._limit_gain = float(configuration_limit.gain)
        self._max_velocity = np.asarray(velocity_limit.limit, dtype=float)
        self._pairs = list(collision_limit.geom_id_pairs)
        self._pair_bodies = [(model.geom_bodyid[a], model.geom_bodyid[b]) for a, b in self._pairs]
        self._collision_gain = float(collision_limit.gain)
        self._min_distance = float(collision_limit.minimum_distance_from_collisions)
        self._detection = float(collision_limit.collision_detection_distance)
        self._relaxation = float(collision_limit.bound_relaxation)
        self._jacp, self._jacr = np.empty((3, nv)), np.empty((3, nv))
        self._jac1, self._jac2 = np.empty((3, nv)), np.empty((3, nv))
        self._fromto = np.empty(6)
        self._quat = np.empty(4)
        self._eye = np.eye(nv)

    def build(self, data: mujoco.MjData, target: mink.SE3, dt: float) -> IkQp:
        """The QP at data's configuration (kinematics and comPos already computed)."""
        H, c = self._objective(data, target)
        q = data.qpos
        step = self._max_velocity * dt
        upper = np.minimum(self._limit_gain * (self._upper - q), step)
        lower = np.maximum(-self._limit_gain * (q - self._lower), -step)
        G, h = self._collision_rows(data, dt)
        return IkQp(H, c, lower, upper, G, h)

    @staticmethod
    def solve(qp: IkQp) -> np.ndarray | None:
        """The step dq, or None where daqp finds no solution (an infeasible QP)."""
        rows = qp.G.shape[0]
        bupper = np.concatenate([qp.upper, qp.h])
        blower = np.concatenate([qp.lower, np.full(rows, -_UNBOUNDED)])
        sense = np.zeros(bupper.size, dtype=np.intc)
        x, _, exitflag, _ = daqp.solve(qp.H, qp.c, qp.G, bupper, blower, sense)
        return np.asarray(x) if exitflag > 0 else None

    def _objective(self, data: mujoco.MjData, target: mink.SE3) -> tuple[np.ndarray, np.ndarray]:
        # Frame task, as mink.FrameTask: the error is the body twist log(T_bt) and its jacobian
        # -jlog(T_tb) J_b; jlog(T_tb) = ljacinv(-log(T_tb)) = ljacinv(log(T_bt)).
        rotation = data.site_xmat[self._site].reshape(3, 3)
        error = se3_log(self._relative_pose(data, target))
        mujoco.mj_jacSite(self.model, data, self._jacp, self._jacr, self._site)
        body_jacobian = np.vstack([rotation.T @ self._jacp, rotation.T @ self._jacr])
        jacobian = -se3_ljacinv(error) @ body_jacobian
        H, c = _task_objective(
            jacobian, error, self._frame_cost, self._frame_gain, self._frame_lm, self._eye
        )
        # Posture task: error q - q_target (hinges), jacobian the identity.
        posture_error = data.qpos - self._posture.target_q
        H_posture, c_posture = _task_objective(
            self._eye, posture_error, self._posture_cost, self._posture_gain, self._posture_lm,
            self._eye,
        )  # fmt: skip
        return H + H_posture + self._damping * self._eye, c + c_posture

    def _relative_pose(self, data: mujoco.MjData, target: mink.SE3) -> np.ndarray:
        """T_bt = T_b^-1 T_t as mink's wxyz_xyz, by the same quaternion operations as
        `frame.inverse().multiply(target)`."""
        frame_quat, inverse = self._quat, np.empty(7)
        mujoco.mju_mat2Quat(frame_quat, data.site_xmat[self._site])
        mujoco.mju_negQuat(inverse[:4], frame_quat)
        mujoco.mju_rotVecQuat(inverse[4:], -1.0 * data.site_xpos[self._site], inverse[:4])
        relative = np.empty(7)
        mujoco.mju_mulQuat(relative[:4], inverse[:4], target.wxyz_xyz[:4])
        mujoco.mju_rotVecQuat(relative[4:], target.wxyz_xyz[4:], inverse[:4])
        relative[4:] += inverse[4:]
        return relative

    def _collision_rows(self, data: mujoco.MjData, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """mink.CollisionAvoidanceLimit's rows for the pairs within the detection distance."""
        rows, bounds = [], []
        for (geom1, geom2), (body1, body2) in zip(self._pairs, self._pair_bodies, strict=True):
            fromto = self._fromto
            distance = mujoco.mj_geomDistance(
                self.model, data, geom1, geom2, self._detection, fromto
            )
            if distance == self._detection:  # nothing within reach: inactive
                continue
            if distance > self._min_distance:
                bound = self._collision_gain * (distance - self._min_distance) / dt
            else:
                bound = 0.0
            normal = fromto[3:] - fromto[:3]
            mujoco.mju_normalize3(normal)
            mujoco.mj_jac(self.model, data, self._jac2, None, fromto[3:], body2)
            mujoco.mj_jac(self.model, data, self._jac1, None, fromto[:3], body1)
            rows.append(-np.sign(distance) * (normal @ (self._jac2 - self._jac1)))
            bounds.append(bound + self._relaxation)
        G = np.array(rows) if rows else np.zeros((0, self.model.nv))
        return G, np.array(bounds)


_EPSILON = 1e-10  # mink.lie's threshold for its small-angle branches (float64)
_EYE3 = np.eye(3)


def _skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def se3_log(wxyz_xyz: np.ndarray) -> np.ndarray:
    """mink.SE3.log: the twist (translation part first) of a pose given as wxyz_xyz."""
    w, x, y, z = (wxyz_xyz[:4] * np.sign(wxyz_xyz[0])).tolist()
    norm = math.sqrt(x * x + y * y + z * z)
    angle_over_norm = 0.0 if norm < _EPSILON else 2 * math.atan2(norm, w) / norm
    omega = angle_over_norm * np.array([x, y, z])
    t2 = float(omega @ omega)
    skew = _skew(omega)
    if t2 < _EPSILON:
        coefficient = 1.0 / 12.0
    else:
        theta = math.sqrt(t2)
        coefficient = (1.0 - 0.5 * theta * math.cos(0.5 * theta) / math.sin(0.5 * theta)) / t2
    vinv = _EYE3 - 0.5 * skew + coefficient * (skew @ skew)
    out = np.empty(6)
    out[:3], out[3:] = vinv @ wxyz_xyz[4:], omega
    return out


def se3_ljacinv(twist: np.ndarray) -> np.ndarray:
    """mink.SE3.ljacinv: the inverse left jacobian of SE(3) at a twist (rho, omega), by mink's
    formulas (SO3.ljacinv, and Barfoot's Q as mink.lie.se3._getQ writes it)."""
    rho, omega = twist[:3], twist[3:]
    x, y, z = omega.tolist()
    t2 = x * x + y * y + z * z
    if t2 < _EPSILON:
        return np.eye(6)
    theta = math.sqrt(t2)
    w = _skew(omega)
    if theta < _EPSILON:
        beta = (1.0 / 12.0) * (1.0 + t2 / 60.0 * (1.0 + t2 / 42.0 * (1.0 + t2 / 40.0)))
    else:
        beta = (1.0 / t2) * (1.0 - (theta * math.sin(theta) / (2.0 * (1.0 - math.cos(theta)))))
    # [omega]x^2 = omega omega' - |omega|^2 I
    so3_inverse = _EYE3 - 0.5 * w + beta * (omega[:, None] * omega - t2 * _EYE3)
    # Q's coefficients (general branch: t2 >= epsilon here)
    t4 = t2 * t2
    sin_theta, cos_theta = math.sin(theta), math.cos(theta)
    b = (theta - sin_theta) / (t2 * theta)
    c = (1.0 - 0.5 * t2 - cos_theta) / t4
    d = (2.0 * theta - 3.0 * sin_theta + theta * cos_theta) / (2.0 * t4 * theta)
    v = _skew(rho)
    vw = v @ w
    wv = vw.T
    wvw = wv @ w
    vww = vw @ w
    q = 0.5 * v + b * (wv + vw + wvw) - c * (vww - vww.T - 3.0 * wvw) + d * (wvw @ w + w @ wvw)
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = so3_inverse
    out[:3, 3:] = -so3_inverse @ q @ so3_inverse
    return out


def _task_objective(
    jacobian: np.ndarray,
    error: np.ndarray,
    cost: np.ndarray,
    gain: float,
    lm_damping: float,
    eye: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """mink.Task.compute_qp_objective: || W (J dq + gain e) ||^2 with Levenberg-Marquardt
    damping lm |W gain e|^2 on dq."""
    weighted_jacobian = cost[:, None] * jacobian
    weighted_error = cost * (-gain * error)
    mu = lm_damping * float(weighted_error @ weighted_error)
    return weighted_jacobian.T @ weighted_jacobian + mu * eye, -weighted_error @ weighted_jacobian
