"""Jerk-limited joint trajectories with ruckig (community edition), sampled by time.

Every new joint target (at the IK rate) replaces the trajectory: ruckig plans from the state the
current trajectory has *at that moment* to the new target, so velocity and acceleration stay
continuous. The streaming loop samples the trajectory at the clock's time, not by counting cycles,
so a late cycle simply samples further along the same smooth curve.

Targets are clamped into the joint limits (minus a margin) *before* ruckig: the community edition
accepts but ignores position limits. Only offline `calculate` of a single target is used; the
`intermediate_positions` feature is avoided because the community edition sends it to a cloud API.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import ruckig

from ecd_robot.errors import ConfigError
from ecd_robot.robot.kinematics import JOINT_LOWER, JOINT_UPPER

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrajectoryLimits:
    max_velocity: float = 1.0  # rad/s (the UR5e allows pi)
    max_acceleration: float = 3.0  # rad/s^2
    max_jerk: float = 30.0  # rad/s^3
    joint_limit_margin: float = 0.1  # rad kept clear of every joint limit

    def __post_init__(self) -> None:
        for name in ("max_velocity", "max_acceleration", "max_jerk"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"trajectory {name} must be positive, got {getattr(self, name)}")

    @property
    def lower(self) -> np.ndarray:
        return JOINT_LOWER + self.joint_limit_margin

    @property
    def upper(self) -> np.ndarray:
        return JOINT_UPPER - self.joint_limit_margin


@dataclass(frozen=True)
class JointSample:
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    finished: bool


class JointTrajectory:
    """The latest ruckig trajectory toward the latest joint target."""

    def __init__(self, q0: np.ndarray, now: float, limits: TrajectoryLimits = TrajectoryLimits()):
        self.limits = limits
        self._ruckig = ruckig.Ruckig(6)
        self._input = ruckig.InputParameter(6)
        self._input.max_velocity = [limits.max_velocity] * 6
        self._input.max_acceleration = [limits.max_acceleration] * 6
        self._input.max_jerk = [limits.max_jerk] * 6
        self._trajectory = ruckig.Trajectory(6)
        self._start: float | None = None
        self.failed_plans = 0  # re-plans ruckig could not compute (the old trajectory stood)
        self.hold(q0, now)

    def hold(self, q: np.ndarray, now: float) -> None:
        """Rest at q from `now` (no motion), e.g. after a re-sync to the measured state."""
        self._plan(np.asarray(q, float), np.zeros(6), np.zeros(6), np.asarray(q, float), now)

    def clamp(self, q_target: np.ndarray) -> tuple[np.ndarray, bool]:
        """q_target clipped into the joint limits minus the margin, and whether it was clipped."""
        # minimum/maximum: np.clip's result for finite targets, without its dispatch cost
        clipped = np.minimum(np.maximum(q_target, self.limits.lower), self.limits.upper)
        return clipped, bool((clipped != q_target).any())

    def set_target(self, q_target: np.ndarray, now: float) -> bool:
        """Re-plan from the state at `now` to q_target (clamped first); True if it was clamped."""
        q_target = np.asarray(q_target, dtype=float)
        if q_target.shape != (6,) or not np.isfinite(q_target).all():
            raise ConfigError(f"joint target must be 6 finite numbers, got {q_target!r}")
        target, clamped = self.clamp(q_target)
        state = self.sample(now)
        self._plan(state.position, state.velocity, state.acceleration, target, now)
        return clamped

    def _plan(self, q, qd, qdd, target, now: float) -> None:
        inp = self._input
        inp.current_position, inp.current_velocity = q.tolist(), qd.tolist()
        # A sample can carry float noise just past the limits; ruckig would reject it.
        bound = self.limits.max_acceleration
        inp.current_acceleration = np.minimum(np.maximum(qdd, -bound), bound).tolist()
        inp.target_position = target.tolist()
        inp.target_velocity, inp.target_acceleration = [0.0] * 6, [0.0] * 6
        trajectory = ruckig.Trajectory(6)
        if not self._calculate(trajectory):
            # ruckig's time synchronisation can fail numerically on rare inputs; each joint on
            # its own time-optimal profile is still within every limit.
            inp.synchronization = ruckig.Synchronization.No
            try:
                ok = self._calculate(trajectory)
            finally:
                inp.synchronization = ruckig.Synchronization.Time
            if not ok:
                if self._start is None:
                    raise ConfigError("ruckig could not plan the first joint trajectory")
                self.failed_plans += 1  # keep following the previous (valid) trajectory
                log.warning("ruckig could not re-plan to %s; the old trajectory stands", target)
                return
        self._trajectory = trajectory
        self._start = now
        self._target = np.asarray(target, float)
        # Where the motion ends: the target, or (braking) wherever the deceleration stops.
        self._final = np.array(self._trajectory.at_time(self._trajectory.duration)[0])

    def _calculate(self, trajectory) -> bool:
        try:
            result = self._ruckig.calculate(self._input, trajectory)
        except ruckig.RuckigError:
            return False
        return result in (ruckig.Result.Working, ruckig.Result.Finished)

    @property
    def end_time(self) -> float:
        """Clock time at which the current motion comes to rest."""
        return self._start + self._trajectory.duration

    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    def sample(self, now: float) -> JointSample:
        """The trajectory's state at time `now` (held at the end once finished)."""
        t = max(0.0, now - self._start)
        duration = self._trajectory.duration
        if t >= duration:
            return JointSample(self._final.copy(), np.zeros(6), np.zeros(6), True)
        p, v, a = self._trajectory.at_time(t)
        return JointSample(np.array(p), np.array(v), np.array(a), False)
