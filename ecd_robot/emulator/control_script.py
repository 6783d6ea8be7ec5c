"""The programs the emulator runs: a model of ur_rtde 1.6.5's RTDE control script.

`RTDEControlInterface` uploads its script (`def rtde_control():` ..., recognised by that first
line and its "RTDE Control Script Loaded" banner) and then drives it through RTDE registers.
This model does, each 2 ms period, what the script's main loop does (ur_rtde 1.6.5's embedded
script, read from the installed library; the C++ side's packing seen on the wire):

- the command id is `input_int_register_0`, its arguments `input_double_register_0..` and
  `input_int_register_1..`; the script answers on `output_int_register_0`: 1 ready, 2 done;
- real-time commands (servoJ, 11) are processed every period and answered ready; any other
  command runs once (until the id returns to 0, when the script is ready again), and is
  answered done when it has finished: a synchronous moveJ only once the arm has arrived;
- servoJ (11): q in doubles 0-5, time 8, lookahead 9, gain 10; the servo keeps the latest
  target every period (the script's servo thread) until servoStop (16);
- moveJ (1): q in doubles 0-5, speed 6, acceleration 7, int 1 = asynchronous; an asynchronous
  move answers done at once and reports its progress in `output_int_register_2` (bit 15 set
  while it runs); stopJ (34) and speedStop (15) end the motion;
- setWatchdog (35, frequency in double 0) is `rtde_set_watchdog("input_int_register_0", f,
  "stop")`: once `input_int_register_0` has not been written by any RTDE package for longer
  than 1/f, the controller stops the program (URScript's "stop" action) and the arm halts;
- stopScript (255) ends the program.

Every other command of ur_rtde's script (speedJ, servoL, forceMode, the kinematics queries, ...)
is not modelled: receiving one is a program error (logged; the program stops, so the client's
command returns False), never a silent success. Any other script is refused (not run).
"""

from __future__ import annotations

import re

import numpy as np

from ecd_robot.drivers.base import DriverError, ServoSettings
from ecd_robot.emulator.controller import (
    PERIOD_S,
    SERVOJ_COMMAND,
    EmulatedController,
    Program,
    ProgramError,
)
from ecd_robot.errors import ConfigError
from ecd_robot.robot.trajectory import JointTrajectory, TrajectoryLimits

READY, DONE = 1, 2
CMD_NONE = 0
CMD_MOVEJ = 1
CMD_SERVOJ = SERVOJ_COMMAND
CMD_SPEED_STOP = 15
CMD_SERVO_STOP = 16
CMD_STOPJ = 34
CMD_SET_WATCHDOG = 35
CMD_STOP_SCRIPT = 255
# The script's real-time commands: processed every period, answered ready (not done).
REALTIME = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})
COMMAND_NAMES = {
    1: "moveJ", 2: "moveJ_IK", 3: "moveL", 4: "moveL_FK", 9: "speedJ", 10: "speedL",
    11: "servoJ", 12: "servoC", 15: "speedStop", 16: "servoStop", 24: "servoL", 33: "stopL",
    34: "stopJ", 35: "setWatchdog", 255: "stopScript",
}  # fmt: skip
ASYNC_RUNNING = 1 << 15  # output_int_register_2: an asynchronous operation runs
ASYNC_RESET = 65536  # the progress word after the script's reset_async_progress()
BANNER = re.compile(r'textmsg\("RTDE Control Script Loaded \(([^)]*)\)"\)')
ARRIVED_RAD = 1e-3  # a moveJ has finished when the arm is this close to its target


def recognise(source: str) -> Program | None:
    """The modelled program `source` is, or None (refused)."""
    lines = source.lstrip().splitlines()
    banner = BANNER.search(source)
    if lines and lines[0].strip() == "def rtde_control():" and banner is not None:
        return RtdeControlScript(banner.group(1))
    return None


class RtdeControlScript:
    """ur_rtde's control script, modelled (module docstring)."""

    def __init__(self, build: str = "") -> None:
        self.name = "rtde_control"
        self.build = build  # the script's own build stamp, from its banner
        self._started = False
        self._executing = False  # a non-real-time command has been taken
        self._servoing = False
        self._servo_q: np.ndarray | None = None
        self._move: JointTrajectory | None = None
        self._move_blocks = False  # a synchronous moveJ: the main loop waits for it
        self._watchdog_hz: float | None = None

    # ----------------------------------------------------------------- the main loop
    def step(self, c: EmulatedController) -> None:
        regs = c.registers
        if not self._started:
            self._started = True
            regs.output_int[2] = ASYNC_RESET
            regs.output_int[0] = READY
        self._check_watchdog(c)
        if self._move is not None:
            self._follow_move(c)
        if self._move_blocks:
            return  # inside movej(): no command is read until the arm arrives
        if self._servoing and self._servo_q is not None:
            c.servo_target = self._servo_q
        cmd = regs.input_int[0]
        if cmd in REALTIME:
            self._realtime(c, cmd)
            regs.output_int[0] = READY
        elif cmd == CMD_NONE:
            self._executing = False
            regs.output_int[0] = READY
        elif not self._executing:
            self._executing = True
            self._command(c, cmd)

    def stop(self, c: EmulatedController) -> None:
        self._move, self._move_blocks, self._servoing = None, False, False
        c.registers.output_int[2] &= ~ASYNC_RUNNING

    # ----------------------------------------------------------------- commands
    def _realtime(self, c: EmulatedController, cmd: int) -> None:
        if cmd != CMD_SERVOJ:
            raise ProgramError(_not_modelled(cmd))
        d = c.registers.input_double
        if not np.isfinite(d[0:11]).all():
            raise ProgramError(f"servoj: non-finite arguments {d[0:11]}")
        try:
            settings = ServoSettings(PERIOD_S, lookahead_time=d[9], gain=d[10])
        except DriverError as exc:
            raise ProgramError(f"servoj: {exc}") from exc
        if settings != c.arm.settings:
            c.arm.settings = settings
        self._stop_async_move(c)
        self._servo_q = np.array(d[0:6])
        self._servoing = True
        c.servo_target = self._servo_q

    def _command(self, c: EmulatedController, cmd: int) -> None:
        regs = c.registers
        d = regs.input_double
        if cmd == CMD_MOVEJ:
            self._stop_async_move(c)
            self._start_move(c, np.array(d[0:6]), speed=d[6], acceleration=d[7])
            if regs.input_int[1] == 1:
                regs.output_int[2] |= ASYNC_RUNNING
            else:
                self._move_blocks = True
                return  # done is answered when the arm arrives
        elif cmd == CMD_SERVO_STOP:
            self._servoing = False
            c.arm.stop()
        elif cmd in (CMD_SPEED_STOP, CMD_STOPJ):
            self._stop_async_move(c)
            self._servoing = False
            c.arm.stop()
        elif cmd == CMD_SET_WATCHDOG:
            if not d[0] > 0:
                raise ProgramError(f"rtde_set_watchdog: frequency {d[0]} must be positive")
            self._watchdog_hz = d[0]
            c.input_updated.setdefault("input_int_register_0", c.time)
        elif cmd == CMD_STOP_SCRIPT:
            c.log.append("Received stop script!")
            c.stop_program("stopScript")
            return
        else:
            raise ProgramError(_not_modelled(cmd))
        regs.output_int[0] = DONE

    # ----------------------------------------------------------------- motion
    def _start_move(self, c: EmulatedController, q: np.ndarray, speed: float, acceleration: float):
        if not (speed > 0 and acceleration > 0):
            raise ProgramError(f"movej: speed {speed} and acceleration {acceleration} must be > 0")
        # The controller's own joint limits, no margin (the margin is our control stack's).
        limits = TrajectoryLimits(
            max_velocity=speed, max_acceleration=acceleration, max_jerk=40.0 * acceleration,
            joint_limit_margin=0.0,
        )  # fmt: skip
        now = c.time
        move = JointTrajectory(np.asarray(c.outputs["actual_q"]), now, limits)
        try:
            if move.set_target(q, now):  # True: it had to be clamped into the limits
                raise ProgramError(f"movej: target {np.round(q, 4).tolist()} is out of reach")
        except ConfigError as exc:
            raise ProgramError(f"movej: {exc}") from exc
        self._servoing = False
        self._move = move

    def _follow_move(self, c: EmulatedController) -> None:
        assert self._move is not None
        sample = self._move.sample(c.time + PERIOD_S)
        c.servo_target = sample.position
        actual = np.asarray(c.outputs["actual_q"])
        arrived = np.abs(actual - self._move.target).max() < ARRIVED_RAD
        if sample.finished and (arrived or c.time > self._move.end_time + 2.0):
            self._move = None
            c.registers.output_int[2] &= ~ASYNC_RUNNING
            if self._move_blocks:
                self._move_blocks = False
                c.registers.output_int[0] = DONE

    def _stop_async_move(self, c: EmulatedController) -> None:
        if self._move is not None and not self._move_blocks:
            self._move = None
            c.registers.output_int[2] &= ~ASYNC_RUNNING

    # ----------------------------------------------------------------- the watchdog
    def _check_watchdog(self, c: EmulatedController) -> None:
        if self._watchdog_hz is None:
            return
        last = c.input_updated.get("input_int_register_0", c.time)
        if c.time - last > 1.0 / self._watchdog_hz:
            raise ProgramError(
                f"watchdog: input_int_register_0 not updated for {c.time - last:.3f} s "
                f"(minimum {self._watchdog_hz:g} Hz)"
            )


def _not_modelled(cmd: int) -> str:
    name = COMMAND_NAMES.get(cmd, f"command {cmd}")
    return f"ur_rtde's {name} ({cmd}) is not modelled by the emulator"
