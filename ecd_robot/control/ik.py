"""Differential IK for the TCP with mink on the daqp QP solver.

mink defines the problem and integrates the configuration; each step's QP is assembled by
`ik_qp.TcpIkQp` (mink's objective and limits, built in one pass) and solved by daqp directly.

A position target with a fixed tool-down orientation, a posture task toward home against
singularities and null-space drift, and the limits the QP enforces every step: joint ranges (with a
margin), joint speeds, and a minimum distance between the gripper/wrist and the table. The solver
integrates on its own *commanded* configuration; it re-synchronises to the measured one only when
the two drift apart, so servo lag is never fed back into the IK.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import mujoco
import numpy as np

from ecd_robot.control.ik_qp import TcpIkQp
from ecd_robot.errors import ConfigError, EcdError
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.robot.kinematics import HOME_Q, load_arm_model, tool_down

DAMPING = 1e-3  # Levenberg-Marquardt damping on every joint (mink.solve_ik's `damping`)

# Geoms kept clear of the table: the gripper, the fingers and the last two wrist links.
TABLE_CLEARANCE_BODIES = ("wrist_2_link", "wrist_3_link", "gripper", "finger_left", "finger_right")


class IkError(EcdError):
    """The IK cannot take a step from the current configuration."""


@dataclass(frozen=True)
class IkConfig:
    rate_hz: float = 125.0
    position_cost: float = 1.0
    orientation_cost: float = 0.5
    lm_damping: float = 1.0
    posture_cost: float = 1e-3  # 1e-2 left a 0.3 mm steady-state pull toward home
    max_joint_velocity: float = 1.0  # rad/s, a third of the UR5e's 180 deg/s
    # rad kept clear of every joint limit: above the trajectory's and the safety layer's 0.1, so
    # IK solutions are never clamped downstream
    limit_margin: float = 0.11
    table_clearance: float = 0.01  # m between the clearance geoms and the table
    # rad (about 4.6 deg) sent-vs-measured before re-sync: above the servo lag at full planner
    # speed (0.8 rad/s x 0.05 s lookahead = 0.04 rad)
    resync_threshold: float = 0.08
    # The tool's turn about its axis (rad; 0 = the home pose's). The posture target's wrist 3
    # turns with it, so the two tasks agree.
    tool_yaw: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rate_hz", "max_joint_velocity", "resync_threshold"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"ik {name} must be positive, got {getattr(self, name)}")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class IkStep:
    q_cmd: np.ndarray  # the new commanded arm configuration
    position_error: float  # m, |target - TCP(q_cmd)|
    resynced: bool  # the commanded configuration was reset to the measured one
    blocked: bool = False  # the step would have brought the gripper too close to the table


class TcpIk:
    """One `step` per IK cycle: move the commanded configuration toward a TCP position target."""

    def __init__(self, cfg: IkConfig = IkConfig(), model: mujoco.MjModel | None = None) -> None:
        self.cfg = cfg
        self.model = model if model is not None else load_arm_model()
        self.configuration = mink.Configuration(self.model)
        if self.model.nq != 6:
            raise ConfigError(f"IK needs the 6-joint arm model, got nq = {self.model.nq}")
        self.tcp_task = mink.FrameTask(
            "tcp", "site", cfg.position_cost, cfg.orientation_cost, lm_damping=cfg.lm_damping
        )
        self.posture_task = mink.PostureTask(self.model, cost=cfg.posture_cost)
        posture = HOME_Q.copy()
        posture[5] += cfg.tool_yaw
        self.posture_task.set_target(posture)
        self._orientation = mink.SO3.from_matrix(tool_down(cfg.tool_yaw))
        self._clearance, self._table = self._clearance_geoms(), self.model.geom("table").id
        self._tcp_site = self.model.site("tcp").id
        self.limits = [
            mink.ConfigurationLimit(self.model, min_distance_from_limits=cfg.limit_margin),
            mink.VelocityLimit(self.model, dict.fromkeys(desc.JOINT_NAMES, cfg.max_joint_velocity)),
            mink.CollisionAvoidanceLimit(
                self.model,
                [(self._clearance, [self._table])],
                minimum_distance_from_collisions=cfg.table_clearance,
                collision_detection_distance=cfg.table_clearance + 0.05,
            ),
        ]
        self.qp = TcpIkQp(self.model, self.tcp_task, self.posture_task, *self.limits, DAMPING)
        self.reset(HOME_Q)

    def _clearance_geoms(self) -> list[int]:
        ids = [self.model.body(name).id for name in TABLE_CLEARANCE_BODIES]
        return [
            g
            for g in range(self.model.ngeom)
            if self.model.geom_bodyid[g] in ids and self.model.geom_contype[g] != 0
        ]

    @property
    def q_cmd(self) -> np.ndarray:
        return self.configuration.q.copy()

    def reset(self, q: np.ndarray) -> None:
        """Start integrating from arm configuration q."""
        self.configuration.update(np.asarray(q, dtype=float).copy())

    def tcp_position(self) -> np.ndarray:
        return self.configuration.data.site_xpos[self._tcp_site].copy()

    def step(self, p_target: np.ndarray, q_meas: np.ndarray | None = None) -> IkStep:
        """One QP step of length dt toward TCP position p_target (base frame), tool down."""
        p_target = np.asarray(p_target, dtype=float)
        if p_target.shape != (3,) or not np.isfinite(p_target).all():
            raise ConfigError(f"IK target must be 3 finite numbers, got {p_target!r}")
        resynced = False
        if q_meas is not None and np.abs(self.q_cmd - q_meas).max() > self.cfg.resync_threshold:
            self.reset(q_meas)
            resynced = True
        self.tcp_task.set_target(
            mink.SE3.from_rotation_and_translation(self._orientation, p_target)
        )
        qp = self.qp.build(
            self.configuration.data, self.tcp_task.transform_target_to_world, self.cfg.dt
        )
        step = self.qp.solve(qp)
        if step is None:
            raise IkError(
                f"the IK QP has no solution at q = {np.round(self.q_cmd, 3).tolist()} (inside a "
                "joint-limit margin or the table clearance?)"
            )
        q_before, clearance_before = self.q_cmd, self.table_clearance()
        self.configuration.integrate_inplace(step / self.cfg.dt, self.cfg.dt)
        # The QP's collision constraint is first order: against an unreachable target below the
        # table a rotating fingertip creeps through it. A step that ends below the clearance and
        # closer than before is refused, so the IK stops at the boundary instead.
        clearance = self.table_clearance()
        blocked = clearance < self.cfg.table_clearance - 1e-3 and clearance < clearance_before
        if blocked:
            self.configuration.update(q_before)
        error = float(np.linalg.norm(self.tcp_position() - p_target))
        return IkStep(self.q_cmd, error, resynced, blocked)

    def table_clearance(self) -> float:
        """Smallest distance (m) between the clearance geoms and the table (capped at 0.1)."""
        data, fromto = self.configuration.data, np.empty(6)
        return min(
            mujoco.mj_geomDistance(self.model, data, g, self._table, 0.1, fromto)
            for g in self._clearance
        )

    def solve(self, p_target: np.ndarray, tolerance: float = 1e-4, max_steps: int = 2000) -> IkStep:
        """Iterate `step` until the TCP is within `tolerance` of p_target (or max_steps)."""
        result = self.step(p_target)
        for _ in range(max_steps - 1):
            if result.position_error <= tolerance:
                break
            result = self.step(p_target)
        return result
