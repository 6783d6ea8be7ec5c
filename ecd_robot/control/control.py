"""The control stack from a TCP position target to streamed joint commands.

    TCP target (policy, ~10 Hz) -> safety.guard_target -> rate-limited IK target
    -> mink IK (~125 Hz) -> ruckig joint trajectory -> sampled every servo period (500 Hz)
    -> safety.guard_command -> driver.servo_joint

One loop runs every rate: the driver paces it (servoJ's initPeriod/waitPeriod on the arm, one
physics period in simulation) and owns the clock; IK runs when its period has elapsed on that
clock. A late cycle is counted and the trajectory is sampled at the true time, so it never jerks.
In dry-run (shadow) mode everything is computed and logged, but the driver only idles.

Everything a deployment sends goes through the stack: TCP goals, the gripper, and stops. Who
watches (a recorder) listens through `listening`: every servo cycle's command and every safety
event, as they happen.
"""

from __future__ import annotations

import logging
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np

from ecd_robot.control.ik import IkConfig, TcpIk
from ecd_robot.control.safety import SafetyConfig, SafetyEvent, SafetyLayer
from ecd_robot.drivers.base import DriverError, RobotDriver, RobotState
from ecd_robot.errors import ConfigError, EcdError
from ecd_robot.robot.kinematics import JOINT_LOWER, JOINT_UPPER
from ecd_robot.robot.trajectory import JointTrajectory, TrajectoryLimits
from ecd_robot.robot.ur5e_description import TCP_OFFSET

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
    max_tcp_disagreement: float = 0.005  # m, measured TCP vs model FK at start
    # While the gripper closes, a goal that rises is held back whole (`ControlStack.set_goal`),
    # for at most `max_grasp_hold` s per close, in case a gripper never reports that it is done.
    hold_lift_while_closing: bool = True
    max_grasp_hold: float = 3.0
    # N the tool may press down (the measured upward force on it, from the driver's tcp_force,
    # less the start's reading) before the stack yields (`ControlStack._press_floor`), well
    # below the controller's 150 N protective stop; None: never yield (a driver without a
    # force reading never does).
    press_limit: float | None = None
    # m the yielding floor rises per N above the limit, and sinks per N below it, each IK step:
    # slow enough for the ~0.1 s between a command and the force it makes (the contact's
    # stiffness is about 27 N/mm: 1e-6 m/N moves the force ~3% of its error per 8 ms step).
    press_yield: float = 1e-6

    def __post_init__(self) -> None:
        for name in (
            "tcp_speed", "policy_hz", "max_tcp_disagreement", "max_grasp_hold", "press_yield"
        ):  # fmt: skip
            if not getattr(self, name) > 0:
                raise ConfigError(f"control {name} must be positive, got {getattr(self, name)}")
        if self.press_limit is not None and not self.press_limit > 0:
            raise ConfigError(f"control press_limit must be positive or None: {self.press_limit}")


# Called every servo cycle with the state read and the joint command computed for it.
CycleListener = Callable[[RobotState, np.ndarray], None]


def lookahead_lag_warning(lookahead: float, cfg: ControlConfig, limits: SafetyConfig) -> str | None:
    """servoJ's lookahead makes the arm trail its commands by about speed x lookahead. Where
    that reaches the safety layer's tracking limits at the planner's top speeds, the stack will
    stop on its own moves (results/robustness: at 0.2 s, every episode on the way to its start
    pose): said before any motion, rather than found as a tracking_error stop."""
    joint_lag = cfg.trajectory.max_velocity * lookahead
    tcp_lag = cfg.tcp_speed * lookahead
    if joint_lag < limits.max_joint_tracking_error and tcp_lag < limits.max_tcp_tracking_error:
        return None
    return (
        f"servoJ lookahead {lookahead:g} s: at the planner's {cfg.trajectory.max_velocity:g} "
        f"rad/s and {cfg.tcp_speed:g} m/s the arm trails its commands by about {joint_lag:.2f} "
        f"rad and {1000 * tcp_lag:.0f} mm, at or over the safety layer's tracking limits "
        f"({limits.max_joint_tracking_error:g} rad, {1000 * limits.max_tcp_tracking_error:g} mm):"
        " expect tracking_error stops; a lookahead of 0.1 s or less keeps inside them"
    )


class ControlStack:
    """Turns TCP position goals into a safe, smooth joint stream on any RobotDriver."""

    def __init__(
        self,
        driver: RobotDriver,
        safety: SafetyLayer | None = None,
        cfg: ControlConfig = ControlConfig(),
        ik: TcpIk | None = None,
        on_cycle: CycleListener | None = None,
        *,
        dry_run: bool = False,
    ) -> None:
        self.driver = driver
        self.safety = safety if safety is not None else SafetyLayer()
        self.cfg = cfg
        self.ik = ik if ik is not None else TcpIk(cfg.ik)
        self.on_cycle = on_cycle
        self.dry_run = dry_run  # compute and log everything, send nothing (shadow mode)
        self._cycle_listeners: list[CycleListener] = []
        self._event_listeners: list[Callable[[SafetyEvent], None]] = []
        if self.safety.on_event is not None:  # whoever built the layer keeps listening
            self._event_listeners.append(self.safety.on_event)
        self.safety.on_event = self._safety_event
        lag = lookahead_lag_warning(driver.settings.lookahead_time, cfg, self.safety.cfg)
        if lag is not None:
            warnings.warn(lag, RuntimeWarning, stacklevel=2)  # once per place, not per episode
        self.timing = LoopTiming()
        self.q_sent: np.ndarray | None = None
        self.state: RobotState | None = None
        self.gripper_command: bool | None = None  # the last one sent through set_gripper
        self.press_floor: float | None = None  # m, while yielding to a press (_press_floor)
        self._force_zero: np.ndarray | None = None  # the tool force at start (sensor bias)
        self._end_grasp_hold()

    def start(self) -> RobotState:
        """Synchronise every stage to the measured state; the goal is where the TCP is.

        Refuses a start inside the joint-limit margins (the IK could not move out) or with a
        measured TCP that disagrees with the model's (the controller's TCP setting is wrong)."""
        state = self.driver.read_state()
        now = self.driver.now()
        margin = self.safety.cfg.joint_limit_margin
        near = np.flatnonzero((state.q < JOINT_LOWER + margin) | (state.q > JOINT_UPPER - margin))
        if near.size:
            raise EcdError(
                f"joints {near.tolist()} start within {margin} rad of their limits "
                f"(q = {np.round(state.q, 3).tolist()}); move them inward first (pendant/freedrive)"
            )
        self.ik.reset(state.q)
        model_tcp = self.ik.tcp_position()
        offset = float(np.linalg.norm(model_tcp - state.tcp_position))
        if offset > self.cfg.max_tcp_disagreement:
            raise EcdError(
                f"the measured TCP is {1000 * offset:.1f} mm from the model's TCP at the same "
                f"joints; set the controller's TCP to {TCP_OFFSET} m along tool z (setTcp or the "
                "pendant's installation) so both mean the same point"
            )
        self.trajectory = JointTrajectory(state.q, now, self.cfg.trajectory)
        self.safety.resume(state.q, now)
        # Goals and IK live in the model's frame: start both from the model's TCP.
        self.goal = model_tcp.copy()
        self.ik_target = model_tcp.copy()
        self._next_ik = now
        self._last_cycle = None
        self._end_grasp_hold()
        # The force sensor is zeroed in software: at start the tool touches nothing (the start
        # pose is in free space), so what it reads then is its bias (an e-Series's drifts).
        self.press_floor = None
        self._force_zero = None if state.tcp_force is None else state.tcp_force.copy()
        self.q_sent, self.state = state.q.copy(), state
        self.resyncs = 0
        return state

    def set_goal(self, p_target: np.ndarray) -> np.ndarray | None:
        """A new TCP goal (base frame) from the policy; returns the goal the safety layer allows.

        While the gripper closes, a goal that rises is not taken: the goal stays where it was, in
        all three axes (`ControlConfig.hold_lift_while_closing`). A blocking grasp, as deployments
        of a real gripper wait for it. Meta-World's experts lift as soon as the hand is low
        enough, not when the fingers hold; a lift that starts while the fingers still close leaves
        the object behind, and the policy then pushes the half-held object into the table. The
        hammer's expert also carries the hand towards the nail in the same move: with only the
        rise held back, the hand slid 27 mm along the handle while the fingers closed on it and
        dragged the hammer into a 150 N protective stop (results/deploy-sim/README.md). Goals
        that descend or stay level pass, so the descent still centres the hand while it closes."""
        now = self.driver.now()
        p_target = self._hold_lift_while_closing(p_target, now)
        safe = self.safety.guard_target(p_target, self.goal, now)
        if safe is not None:
            self.goal = safe
        return safe

    def set_gripper(self, closed: bool) -> None:
        """Open or close the gripper, guarded like every command: refused (`SafetyStop`) after
        a stop. In dry-run (shadow) mode it is logged, never sent."""
        if not self.safety.guard_gripper(bool(closed), self.driver.now()):
            raise SafetyStop(f"safety stop: {self.safety.stop_reason}")
        if not self.dry_run:
            self.driver.set_gripper(closed)
        self.gripper_command = bool(closed)

    def stop(self, rule: str, detail: str, *, fault: bool = False) -> None:
        """Stop the arm on the deployment's own decision (markers lost, a stale calibration),
        with the reason in the safety log. A `fault` (e.g. an invalid action) also latches the
        safety layer, as its own stops do: only a person's `acknowledge` clears it."""
        now = self.driver.now()
        if fault:
            self.safety.trigger_stop(now, rule, detail)
        else:
            self.safety.note(now, rule, "stop", detail)
        self.driver.stop()

    def now(self) -> float:
        """The driver's clock, which every stage runs on."""
        return self.driver.now()

    def cycles_per_step(self, policy_hz: float) -> int:
        """Servo cycles in one policy step at `policy_hz`."""
        return round(1.0 / (policy_hz * self.driver.settings.period))

    @property
    def events(self) -> list[SafetyEvent]:
        """Every safety event so far, in order."""
        return list(self.safety.events)

    @contextmanager
    def listening(
        self,
        on_cycle: CycleListener | None = None,
        on_event: Callable[[SafetyEvent], None] | None = None,
    ) -> Iterator[None]:
        """While inside: `on_cycle(state, command)` every servo cycle (the command as sent, or
        in dry run as computed) and `on_event(event)` for every safety event."""
        added = [(self._cycle_listeners, on_cycle), (self._event_listeners, on_event)]
        for listeners, listener in added:
            if listener is not None:
                listeners.append(listener)
        try:
            yield
        finally:
            for listeners, listener in added:
                if listener is not None:
                    listeners.remove(listener)

    def _safety_event(self, event: SafetyEvent) -> None:
        for listener in list(self._event_listeners):
            listener(event)

    def _gripper_closing(self) -> bool:
        """Closing, as the driver reports it, or just commanded and not yet in the state read."""
        state = self.state
        if state is None:
            return False
        just_commanded = self.gripper_command is True and not state.gripper_closed
        return state.gripper_closing or just_commanded

    def _end_grasp_hold(self) -> None:
        self._closing_since: float | None = None  # when the current close began
        self._grasp_hold = "idle"  # idle | holding | released (after max_grasp_hold)

    def _hold_lift_while_closing(self, p_target: np.ndarray, now: float) -> np.ndarray:
        closing = self._gripper_closing()
        if not (self.cfg.hold_lift_while_closing and closing):
            self._end_grasp_hold()
            return p_target
        if self._closing_since is None:
            self._closing_since = now
        p = np.asarray(p_target, dtype=float)
        rises = p.shape == (3,) and p[2] > self.goal[2]  # malformed goals go on to the guard
        if not rises or self._grasp_hold == "released":
            return p_target
        if now - self._closing_since > self.cfg.max_grasp_hold:
            self._grasp_hold = "released"  # for the rest of this close
            self.safety.note(
                now, "grasp_settle", "release",
                f"gripper still closing after {self.cfg.max_grasp_hold} s: lifting anyway",
            )  # fmt: skip
            return p_target
        if self._grasp_hold == "idle":
            self.safety.note(now, "grasp_settle", "hold", "goal held while the gripper closes")
            self._grasp_hold = "holding"
        return self.goal.copy()

    def cycle(self) -> RobotState:
        """One servo period: read, check, (IK when due), sample, guard, send.

        A driver failure (lost link, controller stop) stops the driver before it propagates."""
        try:
            return self._cycle()
        except (DriverError, SafetyStop):
            self._stop_driver()
            raise
        except Exception as exc:  # a bug or solver failure must still stop the arm
            self.safety.trigger_stop(self.driver.now(), "internal_error", repr(exc))
            self._stop_driver()
            raise EcdError(f"the control stack failed ({exc!r}); the robot was stopped") from exc

    def _stop_driver(self) -> None:
        try:
            self.driver.stop()
        except DriverError as exc:  # the original failure is the one to report
            log.warning("stopping the driver after a failure also failed: %s", exc)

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
        for listener in self._cycle_listeners:
            listener(state, command)
        if self.dry_run:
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
        target, floor = self.ik_target, self._press_floor(state, now)
        if floor is not None and floor > target[2]:
            target = self.safety.clip_to_workspace(np.array([*target[:2], floor]))
        result = self.ik.step(target)
        if result.blocked:
            self.safety.note(
                now, "table_clearance", "clip", "IK step refused: gripper at the table"
            )
        if self.trajectory.set_target(result.q_cmd, now):
            self.safety.note(now, "joint_limit", "clip", "IK target clamped to the joint margin")
        self._next_ik = max(self._next_ik + dt, now)  # a late IK step is not repeated to catch up
        self.timing.ik.append(time.perf_counter() - started)

    def _press_floor(self, state: RobotState, now: float) -> float | None:
        """The lowest height (m) the IK target may take while the stack yields to the tool
        pressing down; None while it does not.

        A policy that pushes a held object into the table (Meta-World's experts aim the hand at
        the object's centre, below where a grasp holds it) drives the servo into it, towards the
        controller's 150 N protective stop (80 N of press on every push episode). Above
        `press_limit` the stack yields: the target goes no lower than the TCP's height at the
        press's onset, a floor that then rises or sinks by `press_yield` per N over or under the
        limit, so the press settles at the limit however low the policy aims. Once the press is
        off and the policy's goal is at or above the TCP, the floor goes. It bounds the steady
        press, not the peaks of a grasp's onset or a drag (results/deploy-sim/press-limit)."""
        limit = self.cfg.press_limit
        if limit is None or state.tcp_force is None or self._force_zero is None:
            return None
        press = float(state.tcp_force[2] - self._force_zero[2])
        tcp_z = float(state.tcp_position[2])
        if self.press_floor is None:
            if press > limit:
                self.press_floor = tcp_z
                self.safety.note(
                    now, "press_limit", "clip",
                    f"the tool presses down with {press:.0f} N (limit {limit:g} N): yielding",
                )  # fmt: skip
        elif press < 0.25 * limit and self.goal[2] >= tcp_z:
            self.press_floor = None  # lifted away: nothing pressed, nothing to yield to
        else:
            self.press_floor += self.cfg.press_yield * (press - limit)
        return self.press_floor

    def move_to(
        self, p_target: np.ndarray, tolerance: float = 0.001, timeout: float = 10.0
    ) -> RobotState:
        """Drive the TCP to p_target (clipped by the safety layer), step by step, until within
        `tolerance` and at rest; raises SafetyStop, or EcdError on timeout."""
        deadline = self.driver.now() + timeout
        p_target = np.asarray(p_target, dtype=float)
        next_goal = self.driver.now()
        while True:
            state, next_goal = self._paced_cycle(p_target, next_goal)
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

    def hold(self, p_target: np.ndarray, seconds: float) -> RobotState:
        """Keep the TCP at p_target for `seconds` (e.g. while the gripper moves), with the
        fresh goals the safety watchdog expects; raises SafetyStop."""
        p_target = np.asarray(p_target, dtype=float)
        until, next_goal = self.driver.now() + seconds, self.driver.now()
        state = self.state
        while self.driver.now() < until:
            state, next_goal = self._paced_cycle(p_target, next_goal)
        return state

    def _paced_cycle(self, p_target: np.ndarray, next_goal: float) -> tuple[RobotState, float]:
        """One servo cycle, with a new goal when the policy period is due (each step-capped)."""
        if self.driver.now() >= next_goal:
            if self.set_goal(p_target) is None:
                raise SafetyStop(f"safety stop: {self.safety.stop_reason}")
            next_goal += 1.0 / self.cfg.policy_hz
        return self.cycle(), next_goal
