"""The safety layer: independent of the policy, in front of every driver.

Three places are guarded. TCP targets (policy rate): NaN rejected with a stop, clipped into the
workspace box, rate-limited per step. Joint commands (every servo cycle): joint-limit margins,
joint velocity and acceleration caps, a TCP speed cap through forward kinematics. Measured state
(every cycle): controller protective/emergency stop, a frozen state stream, tracking error, a TCP
outside the workspace, stale targets (hold, then stop) and a watchdog on the loop itself.

Every limit that acts appends a `SafetyEvent` with its reason. A stop latches: nothing here resets
it except `acknowledge`, which only a person's decision may call (nothing in ecd calls it on its
own); a controller protective stop must also be cleared on the robot itself.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ecd_robot.errors import ConfigError
from ecd_robot.robot.kinematics import JOINT_LOWER, JOINT_UPPER, dh_tcp_position
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW


@dataclass(frozen=True)
class SafetyConfig:
    workspace_low: tuple[float, float, float] = WORKSPACE_LOW
    workspace_high: tuple[float, float, float] = WORKSPACE_HIGH
    workspace_tolerance: float = 0.01  # m a *measured* TCP may be outside before a stop
    max_target_step: float = 0.02  # m per TCP target (per policy step)
    max_tcp_speed: float = 0.25  # m/s on the commanded stream
    max_joint_velocity: float = 1.0  # rad/s
    max_joint_acceleration: float = 3.0  # rad/s^2 (velocity change per cycle / dt)
    joint_limit_margin: float = 0.1  # rad
    max_joint_tracking_error: float = 0.15  # rad, commanded vs measured
    max_tcp_tracking_error: float = 0.03  # m
    tracking_error_duration: float = 0.2  # s the error must persist before a stop
    stale_target_hold: float = 0.3  # s without a new target: hold the position
    stale_target_stop: float = 1.0  # s without a new target: stop
    stale_state_stop: float = 0.1  # s without a new robot state timestamp: stop
    watchdog_timeout: float = 0.05  # s between loop cycles before a stop
    servo_period: float = 0.002  # s; a late cycle may move at most 1.5 periods' worth

    def __post_init__(self) -> None:
        low, high = np.array(self.workspace_low), np.array(self.workspace_high)
        if low.shape != (3,) or high.shape != (3,) or not (low < high).all():
            raise ConfigError(f"workspace box must have low < high on x, y, z: {low} / {high}")
        for name, value in vars(self).items():
            number = isinstance(value, int | float) and not isinstance(value, bool)
            if number and not value > 0:
                raise ConfigError(f"safety {name} must be positive, got {value}")
        if self.stale_target_hold >= self.stale_target_stop:
            raise ConfigError("stale_target_hold must be shorter than stale_target_stop")


@dataclass(frozen=True)
class SafetyEvent:
    time: float
    rule: str  # e.g. "workspace", "tcp_speed", "tracking_error"
    action: str  # clip | hold | stop
    detail: str


def tcp_position(q: np.ndarray) -> np.ndarray:
    return dh_tcp_position(q)


def _norm(v: np.ndarray) -> float:
    """np.linalg.norm of a vector (the same sqrt of the dot product), without its dispatch:
    the 500 Hz path takes several."""
    return math.sqrt(v @ v)


def _mm(p: np.ndarray) -> str:
    """A position for an event's text, in m to 0.1 mm (np.round's str is ~10x slower, and the
    workspace clip fires every policy step while a policy pushes at a wall)."""
    return "[" + ", ".join(f"{x:.4f}" for x in p.tolist()) + "]"


@dataclass
class SafetyLayer:
    cfg: SafetyConfig = field(default_factory=SafetyConfig)
    on_event: Callable[[SafetyEvent], None] | None = None

    def __post_init__(self) -> None:
        self.events: list[SafetyEvent] = []
        self.stopped = False
        self.stop_reason = ""
        self._low, self._high = np.array(self.cfg.workspace_low), np.array(self.cfg.workspace_high)
        self._q_lower = JOINT_LOWER + self.cfg.joint_limit_margin
        self._q_upper = JOINT_UPPER - self.cfg.joint_limit_margin
        self._last_q: np.ndarray | None = None
        self._last_qd = np.zeros(6)
        self._last_tcp: np.ndarray | None = None
        self._last_command_time: float | None = None
        self._last_target_time: float | None = None
        self._last_tick: float | None = None
        self._last_state_stamp: tuple[float, float] | None = None  # (stamp, when first seen)
        self._tracking_since: float | None = None
        self.holding = False

    # -- events -------------------------------------------------------------------------------
    def _event(self, now: float, rule: str, action: str, detail: str) -> None:
        event = SafetyEvent(now, rule, action, detail)
        self.events.append(event)
        if self.on_event is not None:
            self.on_event(event)

    def trigger_stop(self, now: float, rule: str, detail: str) -> None:
        """Latch a stop (once); the loop must stop the driver and send nothing more."""
        if not self.stopped:
            self.stopped, self.stop_reason = True, f"{rule}: {detail}"
            self._event(now, rule, "stop", detail)

    def acknowledge(self, now: float, who: str, q_measured: np.ndarray) -> None:
        """A person clears the latched stop; motion restarts at rest from the measured q."""
        self._event(now, "acknowledge", "clear", f"stop cleared by {who} ({self.stop_reason})")
        self.stopped, self.stop_reason = False, ""
        self.resume(q_measured, now)

    def note(self, now: float, rule: str, action: str, detail: str) -> None:
        """An event from another stage whose limit acted (trajectory clamp, IK refusal)."""
        self._event(now, rule, action, detail)

    def guard_gripper(self, closed: bool, now: float) -> bool:
        """Whether a gripper command may go out: never after a stop (the log says it was
        refused), as no other command does."""
        if self.stopped:
            self._event(
                now,
                "gripper",
                "refuse",
                f"{'close' if closed else 'open'} refused after a stop: {self.stop_reason}",
            )
            return False
        return True

    def clip_to_workspace(self, p: np.ndarray) -> np.ndarray:
        return np.clip(p, self._low, self._high)

    # -- TCP targets ----------------------------------------------------------------------------
    def guard_target(
        self, p_target: np.ndarray, p_previous: np.ndarray, now: float
    ) -> np.ndarray | None:
        """A safe TCP target: finite, in the workspace, at most max_target_step from the last."""
        p = np.asarray(p_target, dtype=float)
        if p.shape != (3,) or not np.isfinite(p).all():
            self.trigger_stop(
                now, "invalid_target", f"TCP target {p_target!r} is not 3 finite numbers"
            )
            return None
        since_last = None if self._last_target_time is None else now - self._last_target_time
        self._last_target_time = now
        clipped = np.minimum(np.maximum(p, self._low), self._high)  # np.clip, for finite p
        if (clipped != p).any():
            self._event(now, "workspace", "clip", f"target {_mm(p)} clipped to {_mm(clipped)}")
        step = clipped - np.asarray(p_previous, dtype=float)
        distance = _norm(step)
        # Per target, and per unit time: goals sent faster than the policy rate gain nothing.
        cap = self.cfg.max_target_step
        if since_last is not None:
            cap = min(cap, self.cfg.max_tcp_speed * max(since_last, self.cfg.servo_period))
        if distance > cap:
            clipped = p_previous + step * (cap / distance)
            self._event(
                now,
                "target_step",
                "clip",
                f"target step {distance:.4f} m capped to {cap:.4f} m",
            )
        return clipped

    def input_status(self, now: float) -> str:
        """'ok', 'hold' (targets stale: keep still) or 'stop' (targets gone)."""
        if self._last_target_time is None:
            return "ok"
        age = now - self._last_target_time
        if age > self.cfg.stale_target_stop:
            self.trigger_stop(now, "stale_target", f"no TCP target for {age:.2f} s")
            return "stop"
        if age > self.cfg.stale_target_hold:
            if not self.holding:
                self._event(now, "stale_target", "hold", f"no TCP target for {age:.2f} s: holding")
            self.holding = True
            return "hold"
        self.holding = False
        return "ok"

    # -- joint commands -------------------------------------------------------------------------
    def guard_command(self, q: np.ndarray, now: float) -> np.ndarray | None:
        """The joint command actually allowed this cycle, or None once stopped."""
        if self.stopped:
            return None
        if self._last_q is None:  # never rebased: no reference to rate-limit against
            self.trigger_stop(now, "no_reference", "no measured configuration to start from")
            return None
        q = np.asarray(q, dtype=float)
        if q.shape != (6,) or not np.isfinite(q).all():
            self.trigger_stop(
                now, "invalid_command", f"joint command {q!r} is not 6 finite numbers"
            )
            return None
        # minimum/maximum: np.clip's result for finite q, at a fraction of its dispatch cost
        safe = np.minimum(np.maximum(q, self._q_lower), self._q_upper)
        if (safe != q).any():
            joints = np.flatnonzero(safe != q).tolist()
            self._event(now, "joint_limit", "clip", f"joints {joints} clipped to the limit margin")
        safe, tcp = self._cap_motion(safe, now)
        self._remember(safe, tcp, now)
        return safe

    def _cap_motion(self, q: np.ndarray, now: float) -> tuple[np.ndarray, np.ndarray]:
        """The motion-capped command and its TCP position (FK once, on the 500 Hz path)."""
        # A late cycle is allowed at most 1.5 periods of motion, never a catch-up jump.
        dt = min(max(now - self._last_command_time, 1e-4), 1.5 * self.cfg.servo_period)
        step = q - self._last_q
        # Joint speed, then acceleration (the velocity change), then TCP speed: each only shrinks.
        largest_step = float(np.abs(step).max())
        scale = min(1.0, self.cfg.max_joint_velocity * dt / max(largest_step, 1e-12))
        if scale < 1.0:
            self._event(
                now,
                "joint_velocity",
                "clip",
                f"joint speed {largest_step / dt:.3f} rad/s capped",
            )
        qd = step * scale / dt
        dv = qd - self._last_qd
        max_dv = self.cfg.max_joint_acceleration * dt
        largest_dv = float(np.abs(dv).max())
        if largest_dv > max_dv:
            qd = self._last_qd + dv * (max_dv / largest_dv)
            self._event(
                now,
                "joint_acceleration",
                "clip",
                f"joint acceleration {largest_dv / dt:.2f} rad/s^2 capped",
            )
        capped = self._last_q + qd * dt
        tcp = tcp_position(capped)
        speed = _norm(tcp - self._last_tcp) / dt
        if speed > self.cfg.max_tcp_speed:
            capped = self._last_q + (capped - self._last_q) * (self.cfg.max_tcp_speed / speed)
            tcp = tcp_position(capped)
            self._event(
                now,
                "tcp_speed",
                "clip",
                f"TCP speed {speed:.3f} m/s capped to {self.cfg.max_tcp_speed}",
            )
        return capped, tcp

    def _remember(self, q: np.ndarray, tcp: np.ndarray, now: float) -> None:
        dt = min(max(now - self._last_command_time, 1e-4), 1.5 * self.cfg.servo_period)
        self._last_qd = (q - self._last_q) / dt
        self._last_q, self._last_tcp, self._last_command_time = q, tcp, now

    def resume(self, q: np.ndarray, now: float) -> None:
        """(Re)start monitoring from q at rest: after connecting, a planned move the layer did
        not stream, or an acknowledged stop. Loop, input and tracking timers restart too."""
        self._last_q, self._last_tcp = np.asarray(q, float).copy(), tcp_position(q)
        self._last_command_time, self._last_qd = now, np.zeros(6)
        self._last_tick = self._last_target_time = self._tracking_since = None
        self._last_state_stamp, self.holding = None, False

    # -- measured state and the loop ------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Called once per loop cycle; a gap longer than the watchdog timeout stops."""
        if self._last_tick is not None and now - self._last_tick > self.cfg.watchdog_timeout:
            self.trigger_stop(
                now, "watchdog", f"control loop silent for {now - self._last_tick:.3f} s"
            )
        self._last_tick = now

    def check_state(self, state, q_commanded: np.ndarray | None, now: float) -> None:
        """Stops on controller stops, a frozen state stream, tracking error, TCP out of the box."""
        if state.protective_stop or state.emergency_stop:
            kind = "protective" if state.protective_stop else "emergency"
            self.trigger_stop(now, "controller_stop", f"the controller reports a {kind} stop")
        elif not state.program_running:
            self.trigger_stop(now, "controller_stop", "the controller stopped executing commands")
        elif state.fault:
            self.trigger_stop(now, "controller_fault", state.fault)
        if self._last_state_stamp is None or state.timestamp != self._last_state_stamp[0]:
            self._last_state_stamp = (state.timestamp, now)
        elif now - self._last_state_stamp[1] > self.cfg.stale_state_stop:
            self.trigger_stop(
                now,
                "stale_state",
                f"robot state frozen for {now - self._last_state_stamp[1]:.3f} s",
            )
        outside = np.maximum(self._low - state.tcp_position, state.tcp_position - self._high).max()
        if outside > self.cfg.workspace_tolerance:
            self.trigger_stop(
                now,
                "workspace",
                f"measured TCP {_mm(state.tcp_position)} is {outside:.3f} m outside",
            )
        if q_commanded is not None:
            self._check_tracking(state, q_commanded, now)

    def _check_tracking(self, state, q_commanded: np.ndarray, now: float) -> None:
        joint_error = float(np.abs(q_commanded - state.q).max())
        # The command is usually the last one this layer guarded, whose TCP it already knows.
        commanded_tcp = self._last_tcp if q_commanded is self._last_q else tcp_position(q_commanded)
        tcp_error = _norm(commanded_tcp - state.tcp_position)
        if (
            joint_error <= self.cfg.max_joint_tracking_error
            and tcp_error <= self.cfg.max_tcp_tracking_error
        ):
            self._tracking_since = None
            return
        if self._tracking_since is None:
            self._tracking_since = now
        elif now - self._tracking_since >= self.cfg.tracking_error_duration:
            self.trigger_stop(
                now,
                "tracking_error",
                f"joint error {joint_error:.3f} rad, TCP error {tcp_error:.4f} m "
                f"for {now - self._tracking_since:.2f} s",
            )
