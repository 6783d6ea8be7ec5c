"""The emulated UR controller: our MuJoCo UR5e under a 500 Hz real-time loop, with the state a UR
controller keeps (robot and safety modes, the program's runtime state, RTDE registers, digital
outputs) and the values it publishes on RTDE.

Every interface of the emulator (RTDE, dashboard, script ports) reads and writes this object
under its lock; the loop thread advances it one 2 ms period at a time: the running program
(`program`, see `control_script.py`) reads the input registers and commands the arm, the arm
steps (`MujocoUR5eDriver`: servo filter, collision and deviation protective stops), and the
published values are refreshed. Subscribers (RTDE sessions) are called after every period.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ecd_robot.drivers.base import ProtectiveStopError, ServoSettings
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.emulator.rtde_protocol import OUTPUT_TYPES, TYPE_FORMATS

PERIOD_S = 0.002  # e-Series: 500 Hz
SERVOJ_COMMAND = 11  # ur_rtde's command id of servoJ (control_script.py)

# robot_mode (RTDE guide)
ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
ROBOT_MODE_NAMES = {3: "POWER_OFF", 4: "POWER_ON", 5: "IDLE", 7: "RUNNING"}
# safety_mode / safety_status
SAFETY_NORMAL = 1
SAFETY_PROTECTIVE_STOP = 3
SAFETY_SAFEGUARD_STOP = 5
SAFETY_ROBOT_EMERGENCY_STOP = 7
SAFETY_NAMES = {1: "NORMAL", 3: "PROTECTIVE_STOP", 5: "SAFEGUARD_STOP", 7: "ROBOT_EMERGENCY_STOP"}
# runtime_state
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
# robot_status_bits
STATUS_POWER_ON = 1 << 0
STATUS_PROGRAM_RUNNING = 1 << 1
# safety_status_bits
SAFETY_BIT_NORMAL = 1 << 0
SAFETY_BIT_PROTECTIVE_STOPPED = 1 << 2
SAFETY_BIT_SAFEGUARD_STOPPED = 1 << 4
SAFETY_BIT_ROBOT_EMERGENCY_STOPPED = 1 << 6
SAFETY_BIT_EMERGENCY_STOPPED = 1 << 7
JOINT_MODE_RUNNING = 253
# A protective stop can be unlocked from the dashboard only this long after it happened.
UNLOCK_DELAY_S = 5.0


class Program(Protocol):
    """A running URScript program, as the emulator models it."""

    name: str

    def step(self, controller: EmulatedController) -> None:
        """One controller period: read registers, command the arm."""
        ...

    def stop(self, controller: EmulatedController) -> None:
        """The program is stopped (dashboard stop, a new program, a safety stop)."""
        ...


def matrix_to_pose(t: np.ndarray) -> list[float]:
    """A 4x4 transform as a UR pose (x, y, z, rx, ry, rz; rotation as an axis-angle vector)."""
    r = t[:3, :3]
    cos = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    theta = math.acos(cos)
    if theta < 1e-9:
        axis = np.zeros(3)
    elif math.pi - theta < 1e-6:  # near pi: the axis from the diagonal
        axis = np.sqrt(np.maximum((np.diag(r) + 1.0) / 2.0, 0.0))
        signs = np.sign([r[0, 1] + r[1, 0], r[0, 2] + r[2, 0], r[1, 2] + r[2, 1]])
        axis[1] *= signs[0] or 1.0
        axis[2] *= signs[1] or 1.0
        axis *= theta
    else:
        w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
        axis = w / (2.0 * math.sin(theta)) * theta
    return [*map(float, t[:3, 3]), *map(float, axis)]


def _zero(kind: str) -> object:
    fmt = TYPE_FORMATS[kind]
    if kind.startswith("VECTOR"):
        n = int(fmt[0])
        return (0.0,) * n if fmt.endswith("d") else (0,) * n
    return 0.0 if fmt == "d" else (False if fmt == "?" else 0)


@dataclass
class Registers:
    """The controller's general-purpose RTDE registers."""

    input_int: list[int] = field(default_factory=lambda: [0] * 48)
    input_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    input_bits: int = 0  # bits 0-63
    output_int: list[int] = field(default_factory=lambda: [0] * 48)
    output_double: list[float] = field(default_factory=lambda: [0.0] * 48)
    output_bits: int = 0


class EmulatedController:
    """The controller's state and its 500 Hz loop (module docstring)."""

    def __init__(self, arm: MujocoUR5eDriver | None = None, realtime: bool = True) -> None:
        self.arm = arm if arm is not None else MujocoUR5eDriver(ServoSettings())
        self.arm.connect()
        self.realtime = realtime
        self.lock = threading.RLock()
        self.tick = threading.Condition(self.lock)
        self.registers = Registers()
        # Controller time at which an RTDE input package last wrote each field (the watchdog).
        self.input_updated: dict[str, float] = {}
        # Host clock at which each servoJ package arrived (the latest 20,000): the servo cycle
        # as the controller sees it, for `bench/emulator_servo.py`.
        self.servo_arrivals: deque[float] = deque(maxlen=20_000)
        self.powered = True
        self.brakes_released = True
        self.safety_mode = SAFETY_NORMAL
        self.stopped_at = 0.0  # controller time of the latest safety stop
        self.program: Program | None = None
        self.loaded_program = ""
        self.digital_outputs = 0  # standard (bits 0-7) and configurable (bits 8-15)
        self.servo_target: np.ndarray | None = None  # what the program streams this period
        self.cycles = 0
        self.log: list[str] = []  # what happened, in words (program errors, safety events)
        self.on_stop: list[Callable[[str], None]] = []
        # Called after every period with (cycle, published values), in the loop's thread.
        self._subscribers: list[Callable[[int, dict[str, object]], None]] = []
        self._running = False
        self._thread: threading.Thread | None = None
        self.outputs: dict[str, object] = {}
        self._refresh_outputs()

    # ----------------------------------------------------------------- time and the loop
    @property
    def time(self) -> float:
        return self.cycles * PERIOD_S

    def start(self) -> None:
        self._running = True
        self._thread = threading.Thread(target=self._loop, name="ur-controller", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        next_tick = time.monotonic()
        while self._running:
            try:
                self.step()
            except Exception as exc:  # the loop must outlive any one period's failure
                with self.lock:
                    self.log.append(f"controller error: {exc!r}")
                    self.stop_program(f"controller error: {exc!r}")
            next_tick += PERIOD_S
            delay = next_tick - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                # Late (a loaded machine): the lost time is not caught up in a burst of
                # periods, which would starve the RTDE sessions and age every input at once
                # (a false watchdog expiry); controller time runs slow instead. And the
                # interpreter is still handed over, so the sessions' threads apply their
                # inputs between two periods rather than after the switch interval.
                next_tick = time.monotonic()
                time.sleep(0)

    def step(self) -> None:
        """One controller period."""
        with self.lock:
            self.servo_target = None
            if self.program is not None:
                try:
                    self.program.step(self)
                except ProgramError as exc:
                    self.stop_program(f"program error: {exc}")
            self._advance_arm()
            self.cycles += 1
            self._refresh_outputs()
            for subscriber in list(self._subscribers):
                try:
                    subscriber(self.cycles, self.outputs)
                except Exception as exc:  # one session's failure must not stop the others
                    self.log.append(f"RTDE: a session's stream failed and was dropped: {exc!r}")
                    self._subscribers.remove(subscriber)
            self.tick.notify_all()

    def _advance_arm(self) -> None:
        was_stopped = self.arm.protective_stop
        try:
            if self.servo_target is not None and self.motion_allowed:
                self.arm.servo_joint(self.servo_target)
            else:
                self.arm.idle()
        except ProtectiveStopError:
            pass
        if self.arm.protective_stop and not was_stopped:
            self.safety_stop(SAFETY_PROTECTIVE_STOP, self.arm.protective_stop_reason)

    def subscribe(self, callback: Callable[[int, dict[str, object]], None]) -> None:
        with self.lock:
            self._subscribers.append(callback)

    def unsubscribe(self, callback: Callable[[int, dict[str, object]], None]) -> None:
        with self.lock:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

    @property
    def motion_allowed(self) -> bool:
        return (
            self.powered and self.brakes_released and self.safety_mode == SAFETY_NORMAL
            and not self.arm.protective_stop
        )  # fmt: skip

    # ----------------------------------------------------------------- events
    def safety_stop(self, mode: int, reason: str) -> None:
        """A protective, safeguard or emergency stop: the arm holds, the program stops."""
        with self.lock:
            self.safety_mode = mode
            self.stopped_at = self.time
            self.log.append(f"{SAFETY_NAMES.get(mode, mode)}: {reason}")
            if mode != SAFETY_PROTECTIVE_STOP and not self.arm.protective_stop:
                self.arm._trip(reason)  # hold where the arm is
            self.stop_program(f"safety stop ({SAFETY_NAMES.get(mode, mode)})")

    def unlock_protective_stop(self) -> str:
        """The dashboard's `unlock protective stop`: refused within 5 s of the stop."""
        with self.lock:
            if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                return "Protective stop releasing"  # the real server answers so regardless
            if self.time - self.stopped_at < UNLOCK_DELAY_S:
                return (
                    "Cannot unlock protective stop until 5s after occurrence. Always inspect "
                    "cause of protective stop before unlocking"
                )
            self.arm.clear_protective_stop()
            self.safety_mode = SAFETY_NORMAL
            return "Protective stop releasing"

    def release_safeguard(self) -> None:
        """The safeguard input closes again (a person's action): the safeguard stop ends."""
        with self.lock:
            if self.safety_mode == SAFETY_SAFEGUARD_STOP:
                self.arm.clear_protective_stop()
                self.safety_mode = SAFETY_NORMAL

    def release_emergency_stop(self) -> None:
        """The emergency-stop button twisted out: the arm stays powered off until powered on
        and its brakes released again (dashboard `power on`, `brake release`)."""
        with self.lock:
            if self.safety_mode == SAFETY_ROBOT_EMERGENCY_STOP:
                self.arm.clear_protective_stop()
                self.safety_mode = SAFETY_NORMAL
                self.powered = self.brakes_released = False

    def run_program(self, program: Program) -> None:
        with self.lock:
            if self.program is not None:
                self.stop_program("replaced by a new program")
            self.program = program
            self.log.append(f"program started: {program.name}")

    def stop_program(self, reason: str) -> None:
        with self.lock:
            program, self.program = self.program, None
            if program is None:
                return
            program.stop(self)
            self.arm.stop()
            self.log.append(f"program {program.name} stopped: {reason}")
            for listener in self.on_stop:
                listener(reason)

    # ----------------------------------------------------------------- what RTDE publishes
    def _refresh_outputs(self) -> None:
        arm = self.arm
        state = arm._state()
        regs = self.registers
        out: dict[str, object] = {name: _zero(kind) for name, kind in OUTPUT_TYPES.items()}
        q, qd = tuple(map(float, state.q)), tuple(map(float, state.qd))
        target = arm._servo_q
        mode = ROBOT_MODE_POWER_OFF
        if self.powered:
            mode = ROBOT_MODE_RUNNING if self.brakes_released else ROBOT_MODE_IDLE
        status = (STATUS_POWER_ON if self.powered else 0) | (
            STATUS_PROGRAM_RUNNING if self.program is not None else 0
        )
        safety_bits = {
            SAFETY_NORMAL: SAFETY_BIT_NORMAL,
            SAFETY_PROTECTIVE_STOP: SAFETY_BIT_PROTECTIVE_STOPPED,
            SAFETY_SAFEGUARD_STOP: SAFETY_BIT_SAFEGUARD_STOPPED,
            SAFETY_ROBOT_EMERGENCY_STOP: SAFETY_BIT_ROBOT_EMERGENCY_STOPPED
            | SAFETY_BIT_EMERGENCY_STOPPED,
        }[self.safety_mode]
        out.update(
            timestamp=self.time,
            actual_q=q,
            actual_qd=qd,
            target_q=tuple(map(float, target)),
            target_qd=tuple(map(float, arm._servo_qd)),
            actual_TCP_pose=tuple(matrix_to_pose(state.tcp_pose)),
            target_TCP_pose=tuple(matrix_to_pose(state.tcp_pose)),
            # The force part of the wrench (the arm models no torques at the tool).
            actual_TCP_force=(*map(float, state.tcp_force), 0.0, 0.0, 0.0),
            joint_temperatures=(30.0,) * 6,
            actual_main_voltage=48.0,
            actual_robot_voltage=48.0 if self.powered else 0.0,
            actual_joint_voltage=(48.0 if self.powered else 0.0,) * 6,
            robot_mode=mode,
            joint_mode=(JOINT_MODE_RUNNING,) * 6,
            safety_mode=self.safety_mode,
            safety_status=self.safety_mode,
            speed_scaling=1.0 if self.motion_allowed else 0.0,
            target_speed_fraction=1.0,
            runtime_state=RUNTIME_PLAYING if self.program is not None else RUNTIME_STOPPED,
            robot_status_bits=status,
            safety_status_bits=safety_bits,
            actual_digital_output_bits=self.digital_outputs,
            output_bit_registers0_to_31=regs.output_bits & 0xFFFFFFFF,
            output_bit_registers32_to_63=(regs.output_bits >> 32) & 0xFFFFFFFF,
            input_bit_registers0_to_31=regs.input_bits & 0xFFFFFFFF,
            input_bit_registers32_to_63=(regs.input_bits >> 32) & 0xFFFFFFFF,
            actual_execution_time=0.3,
        )
        for i in range(48):
            out[f"output_int_register_{i}"] = regs.output_int[i]
            out[f"output_double_register_{i}"] = regs.output_double[i]
            out[f"input_int_register_{i}"] = regs.input_int[i]
            out[f"input_double_register_{i}"] = regs.input_double[i]
        self.outputs = out

    # ----------------------------------------------------------------- what RTDE writes
    def apply_inputs(self, values: dict[str, object]) -> None:
        """A client's input package (its recipe's fields only)."""
        with self.lock:
            regs = self.registers
            for name in values:
                self.input_updated[name] = self.time
            if values.get("input_int_register_0") == SERVOJ_COMMAND:
                self.servo_arrivals.append(time.monotonic())
            for name, value in values.items():
                if name.startswith("input_int_register_"):
                    regs.input_int[int(name.rsplit("_", 1)[1])] = int(value)  # type: ignore[arg-type]
                elif name.startswith("input_double_register_"):
                    regs.input_double[int(name.rsplit("_", 1)[1])] = float(value)  # type: ignore[arg-type]
                elif name.startswith("input_bit_register_"):
                    bit = int(name.rsplit("_", 1)[1])
                    regs.input_bits = _set_bit(regs.input_bits, bit, bool(value))
                elif name == "input_bit_registers0_to_31":
                    regs.input_bits = (regs.input_bits & ~0xFFFFFFFF) | int(value)  # type: ignore[arg-type]
                elif name == "input_bit_registers32_to_63":
                    high = int(value) << 32  # type: ignore[arg-type]
                    regs.input_bits = (regs.input_bits & 0xFFFFFFFF) | high
            self._apply_digital_outputs(values)

    def _apply_digital_outputs(self, values: dict[str, object]) -> None:
        for mask_name, value_name, shift in (
            ("standard_digital_output_mask", "standard_digital_output", 0),
            ("configurable_digital_output_mask", "configurable_digital_output", 8),
        ):
            if mask_name in values and value_name in values:
                mask = int(values[mask_name]) << shift  # type: ignore[arg-type]
                bits = int(values[value_name]) << shift  # type: ignore[arg-type]
                self.set_digital_outputs(mask, bits)

    def set_digital_outputs(self, mask: int, bits: int) -> None:
        """Write the outputs in `mask`; the gripper follows standard digital output 0 (closed
        when high), as the project's digital-output gripper is wired (`RtdeUR5eDriver`)."""
        with self.lock:
            self.digital_outputs = (self.digital_outputs & ~mask) | (bits & mask)
            self.arm.set_gripper(bool(self.digital_outputs & 1))


def _set_bit(word: int, bit: int, value: bool) -> int:
    return word | (1 << bit) if value else word & ~(1 << bit)


class ProgramError(Exception):
    """A runtime error of the running program: the controller stops it."""
