"""The control stack from a TCP position target to streamed joint commands.

    TCP target (policy, ~10 Hz) -> safety.guard_target -> rate-limited IK target
    -> mink IK (~125 Hz) -> ruckig joint trajectory -> sampled every servo period (500 Hz)
    -> safety.guard_command -> driver.servo_joint

One loop runs every rate: the driver paces it (servoJ's initPeriod/waitPeriod on the arm, one
physics period in simulation) and owns the clock; IK runs when its period has elapsed on that
clock. A late cycle is counted and the trajectory is sampled at the true time, so it never jerks.
In dry-run (shadow) mode everything is computed and logged, but the driver only idles.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ecd_robot.drivers.base import DriverError, RobotDriver, RobotState
from ecd_robot.errors import EcdError
from ecd_robot.robot.ik import IkConfig, TcpIk
from ecd_robot.robot.safety import SafetyLayer
from ecd_robot.robot.trajectory import JointTrajectory, TrajectoryLimits

log = logging.getLogger(__name__)


class SafetyStop(EcdError):
    """The safety layer stopped the robot; the message carries its reason."""


@dataclass
class LoopTiming:
    """Compute time per cycle (s) of the 500 Hz path (trajectory + safety) and of IK steps."""

    servo_path: list[float] = field(default_factory=list)
    ik: list[float] = field(default_factory=list)
    late_cycles: int = 0
    cycles: int = 0

    def summary(self) -> dict[str, float]:
        def pct(values: list[float]) -> dict[str, float]:
            if not values:
                return {}
            ms = 1000 * np.asarray(values)
            return {
                "p50_ms": float(np.median(ms)),
                "p99_ms": float(np.percentile(ms, 99)),
                "max_ms": float(ms.max()),
            }

        return {
            "cycles": self.cycles,
            "late_cycles": self.late_cycles,
            "servo_path": pct(self.servo_path),
            "ik": pct(self.ik),
        }


@dataclass(frozen=True)
class ControlConfig:
    ik: IkConfig = field(default_factory=IkConfig)
    # Planner limits sit below the safety layer's caps (1.0 rad/s, 3.0 rad/s^2), so the caps only
    # act on a fault, never on normal motion.
    trajectory: TrajectoryLimits = field(
        default_factory=lambda: TrajectoryLimits(max_velocity=0.8, max_acceleration=2.5)
    )
    # The IK target approaches the TCP goal at this speed, under the safety layer's 0.25 m/s cap.
    tcp_speed: float = 0.2
    policy_hz: float = 10.0  # how often move_to issues a goal, like a policy would


class ControlStack:
    """Turns TCP position goals into a safe, smooth joint stream on any RobotDriver."""

    def __init__(
        self,
        driver: RobotDriver,
        safety: SafetyLayer | None = None,
        cfg: ControlConfig = ControlConfig(),
        ik: TcpIk | None = None,
        on_cycle: Callable[[RobotState, np.ndarray | None], None] | None = None,
    ) -> None:
        self.driver = driver
        self.safety = safety if safety is not None else SafetyLayer()
        self.cfg = cfg
        self.ik = ik if ik is not None else TcpIk(cfg.ik)
        self.on_cycle = on_cycle
        self.timing = LoopTiming()
        self.q_sent: np.ndarray | None = None
        self.state: RobotState | None = None

    def start(self) -> RobotState:
        """Synchronise every stage to the measured state; the goal is where the TCP is."""
        state = self.driver.read_state()
        now = self.driver.now()
        self.ik.reset(state.q)
        self.trajectory = JointTrajectory(state.q, now, self.cfg.trajectory)
        self.safety.rebase(state.q, now)
        self.goal = state.tcp_position.copy()
        self.ik_target = self.ik.tcp_position()
        self._next_ik = now
        self._last_cycle = None
        self.q_sent, self.state = state.q.copy(), state
        self.resyncs = 0
        return state

    def set_goal(self, p_target: np.ndarray) -> np.ndarray | None:
        """A new TCP goal (base frame) from the policy; returns the goal the safety layer allows."""
        now = self.driver.now()
        safe = self.safety.guard_target(p_target, self.goal, now)
        if safe is not None:
            self.goal = safe
        return safe

    def cycle(self) -> RobotState:
        """One servo period: read, check, (IK when due), sample, guard, send.

        A driver failure (lost link, controller stop) stops the driver before it propagates."""
        try:
            return self._cycle()
        except DriverError:
            try:
                self.driver.stop()
            except DriverError as exc:  # the original failure is the one to report
                log.warning("stopping the driver after a driver error also failed: %s", exc)
            raise

    def _cycle(self) -> RobotState:
        period = self.driver.settings.period
        now = self.driver.now()
        if self._last_cycle is not None and now - self._last_cycle > 1.5 * period:
            self.timing.late_cycles += 1
            log.info("late cycle: %.1f ms since the previous one", 1000 * (now - self._last_cycle))
        self._last_cycle = now
        self.timing.cycles += 1
        self.safety.tick(now)
        state = self.driver.read_state()
        self.state = state
        self.safety.check_state(state, self.q_sent, now)
        if self.safety.input_status(now) == "hold":
            self.goal = self.ik_target.copy()
        if self.safety.stopped:
            self.driver.stop()
            raise SafetyStop(f"safety stop: {self.safety.stop_reason}")
        if now >= self._next_ik:
            self._ik_step(state, now)
        started = time.perf_counter()
        # The command is for the end of this period: sample and guard it at that time.
        command = self.safety.guard_command(
            self.trajectory.sample(now + period).position, now + period
        )
        self.timing.servo_path.append(time.perf_counter() - started)
        if command is None:
            self.driver.stop()
            raise SafetyStop(f"safety stop: {self.safety.stop_reason}")
        if self.on_cycle is not None:
            self.on_cycle(state, command)
        if self.safety.cfg.dry_run:
            self.driver.idle()  # shadow mode: computed and logged, never sent
        else:
            self.driver.servo_joint(command)
            self.q_sent = command
        return state

    def _ik_step(self, state: RobotState, now: float) -> None:
        started = time.perf_counter()
        dt = self.cfg.ik.dt
        step = self.goal - self.ik_target
        distance = float(np.linalg.norm(step))
        max_step = self.cfg.tcp_speed * dt
        self.ik_target = (
            self.goal.copy()
            if distance <= max_step
            else self.ik_target + step * (max_step / distance)
        )
        # The IK integrates on its own commanded configuration. The arm lags what was sent by
        # the servo delay; only a larger gap (pushed, blocked, after a stop) re-syncs the IK.
        if np.abs(self.q_sent - state.q).max() > self.cfg.ik.resync_threshold:
            self.ik.reset(state.q)
            self.resyncs += 1
        result = self.ik.step(self.ik_target)
        self.trajectory.set_target(result.q_cmd, now)
        self._next_ik = max(self._next_ik + dt, now)  # a late IK step is not repeated to catch up
        self.timing.ik.append(time.perf_counter() - started)

    def move_to(
        self, p_target: np.ndarray, tolerance: float = 0.001, timeout: float = 10.0
    ) -> RobotState:
        """Drive the TCP to p_target (clipped by the safety layer), step by step, until within
        `tolerance` and at rest; raises SafetyStop, or EcdError on timeout."""
        deadline = self.driver.now() + timeout
        p_target = np.asarray(p_target, dtype=float)
        next_goal = self.driver.now()
        while True:
            if self.driver.now() >= next_goal:  # goals at the policy rate, each step-capped
                if self.set_goal(p_target) is None:
                    raise SafetyStop(f"safety stop: {self.safety.stop_reason}")
                next_goal += 1.0 / self.cfg.policy_hz
            state = self.cycle()
            at_goal = np.allclose(self.goal, self.safety.clip_to_workspace(p_target))
            if (
                at_goal
                and np.linalg.norm(state.tcp_position - self.goal) < tolerance
                and np.abs(state.qd).max() < 1e-3
            ):
                return state
            if self.driver.now() > deadline:
                raise EcdError(
                    f"TCP did not reach {np.round(p_target, 4)} within {timeout} s "
                    f"(now at {np.round(state.tcp_position, 4)})"
                )
