"""A test double of ur_rtde 1.6.5's RTDEControlInterface, RTDEReceiveInterface and RTDEIOInterface
that models the controller rather than just accepting calls.

One `FakeController` is the robot: modes, joint state, the control script, the watchdog, digital
outputs and a fake clock. The three interface classes talk to it the way the library talks to the
controller. Time moves only when `waitPeriod`, `moveJ` or a test's `advance()` moves it, so tests
are fast and deterministic. Behaviour is taken from ur_rtde's docstrings and the deployment
reference (§1.3, §2); where neither says, the comment at the spot names the assumption.
"""

from __future__ import annotations

import contextlib
import datetime
import math
import socket
import threading
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ecd_robot.robot.kinematics import HOME_Q, JOINT_LOWER, JOINT_UPPER, dh_forward
from ecd_robot.robot.ur5e_description import TCP_OFFSET

ROBOT_MODE_POWER_OFF = 3
ROBOT_MODE_IDLE = 5
ROBOT_MODE_RUNNING = 7
# RTDE safety_mode numbering (UR's RTDE guide; ur_rtde passes the number through unchanged).
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_REDUCED = 2
SAFETY_MODE_PROTECTIVE_STOP = 3
SAFETY_MODE_SAFEGUARD_STOP = 5
SAFETY_MODE_SYSTEM_EMERGENCY_STOP = 6
SAFETY_MODE_ROBOT_EMERGENCY_STOP = 7
EMERGENCY_STOP_MODES = (SAFETY_MODE_SYSTEM_EMERGENCY_STOP, SAFETY_MODE_ROBOT_EMERGENCY_STOP)

FLAG_UPLOAD_SCRIPT = 1
E_SERIES_FREQUENCY = 500.0  # Hz; frequency=-1 means the controller maximum
# ur_rtde's argument checks (assumed from its header constants; they raise std::range_error,
# which pybind11 turns into ValueError).
JOINT_VELOCITY_MAX = 3.14
JOINT_ACCELERATION_MAX = 40.0


def rtde_driver_for(robot: FakeController, **kwargs: Any) -> Any:
    """The real RtdeUR5eDriver, talking to `robot` through the double's interfaces and clock."""
    from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver

    return RtdeUR5eDriver(
        robot.host, control_factory=robot.control_factory, receive_factory=robot.receive_factory,
        io_factory=robot.io_factory, clock=robot.clock, **kwargs,
    )  # fmt: skip


class FakeController:
    """The robot behind the interfaces; tests set its fields and read `calls`."""

    def __init__(self, host: str = "192.168.1.10", q: np.ndarray = HOME_Q) -> None:
        self.host = host
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_MODE_NORMAL
        self.q = np.array(q, dtype=float)
        self.qd = np.zeros(6)
        # The wrench RTDE reports at the TCP (actual_TCP_force): a test sets what it presses with.
        self.tcp_wrench = np.zeros(6)
        self.program_running = False  # until a control interface uploads its script
        self.accept_script = True  # False: the uploaded script does not start (pendant busy)
        self.time = 0.0  # s, the fake clock shared by host and controller
        self.boot_time = 1000.0  # getTimestamp = boot_time + time (s since controller start)
        self.calls: list[tuple[str, tuple]] = []
        self.digital_out = [False] * 8
        self.period = 1.0 / E_SERIES_FREQUENCY
        # Watchdog: armed by setWatchdog; None = not armed.
        self.min_frequency: float | None = None
        self.last_kick = 0.0
        # Servo: the target the controller's servo thread tracks, and its first-order lag.
        self.servoing = False
        self.servo_target: np.ndarray | None = None
        self.lookahead_time = 0.1
        # A target this far (rad) from the previous one in a single servoJ is a trajectory the
        # arm cannot follow (0.05 rad in 2 ms is 25 rad/s): the controller protective-stops.
        self.max_servo_step = 0.05
        self.stale_when_disconnected = False  # True: getters keep the last packet, as ur_rtde's do
        self.frozen_packets = False  # True: the link stays up but packets stop changing
        self.watchdog_scope = "program"  # or "servo"; see _watchdog_deadline
        self.tcp_offset = TCP_OFFSET  # m along tool z: the controller's TCP setting
        # An asynchronous moveJ in progress: (start q, target q, start time, duration).
        self.async_move: tuple[np.ndarray, np.ndarray, float, float] | None = None
        self.async_progress = -1  # getAsyncOperationProgress: 0 while running, <0 when done
        self._connected = True
        self._frozen: dict[str, Any] = {}

    # -- what tests use ---------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected

    @connected.setter
    def connected(self, value: bool) -> None:
        """Setting False is the network cable pulled mid-motion."""
        if self._connected and not value:
            self._frozen = self._sample()
        self._connected = value

    def names(self, prefix: str = "") -> list[str]:
        """The logged call names, optionally only those starting with `prefix`."""
        return [name for name, _ in self.calls if name.startswith(prefix)]

    def clock(self) -> float:
        """The fake time, to pass as the driver's host clock."""
        return self.time

    def advance(self, dt: float) -> None:
        """Let dt seconds pass: the servo thread tracks its target, the watchdog watches."""
        end = self.time + dt
        while self.time < end - 1e-12:
            step = min(self.period, end - self.time)
            deadline = self._watchdog_deadline()
            if deadline is not None and self.time + step >= deadline:
                self._move(max(0.0, deadline - self.time))
                self._stop_program()  # the watchdog's default action shuts the script down
                self.time = end
                return
            self._move(step)

    def trigger_protective_stop(self) -> None:
        """What the safety system does on a collision, overload or impossible trajectory."""
        self.safety_mode = SAFETY_MODE_PROTECTIVE_STOP
        self._stop_program()

    def emergency_stop(self) -> None:
        """The robot's e-stop button: category 1 stop, the script ends.

        Assumption: the robot mode is left as it was (the driver checks the e-stop first)."""
        self.safety_mode = SAFETY_MODE_ROBOT_EMERGENCY_STOP
        self._stop_program()

    def unlock_protective_stop(self) -> None:
        """The dashboard's unlockProtectiveStop: a person's deliberate act, never the driver's."""
        if self.safety_mode == SAFETY_MODE_PROTECTIVE_STOP:
            self.safety_mode = SAFETY_MODE_NORMAL

    def control_factory(
        self,
        hostname: str,
        frequency: float = -1.0,
        flags: int = FLAG_UPLOAD_SCRIPT,
        ur_cap_port: int = 50002,
        rt_priority: int = 0,
    ) -> FakeRTDEControl:
        return FakeRTDEControl(self, hostname, frequency, flags)

    def receive_factory(self, hostname: str, frequency: float = -1.0, *_: Any) -> FakeRTDEReceive:
        return FakeRTDEReceive(self, hostname)

    def io_factory(self, hostname: str, *_: Any) -> FakeRTDEIO:
        return FakeRTDEIO(self, hostname)

    # -- the controller's behaviour ---------------------------------------------------------

    @property
    def protective_stopped(self) -> bool:
        return self.safety_mode == SAFETY_MODE_PROTECTIVE_STOP

    @property
    def emergency_stopped(self) -> bool:
        return self.safety_mode in EMERGENCY_STOP_MODES

    def can_move(self) -> bool:
        return (
            self.program_running
            and self.robot_mode == ROBOT_MODE_RUNNING
            and self.safety_mode in (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED)
        )

    def _watchdog_deadline(self) -> float | None:
        # URScript's rtde_set_watchdog watches its input register whenever the program runs
        # (watchdog_scope "program", the default and the conservative assumption: a blocking
        # moveJ without kicks trips it). "servo" watches only while servoing.
        active = self.servoing if self.watchdog_scope == "servo" else True
        if self.min_frequency is None or not (active and self.program_running):
            return None
        return self.last_kick + 1.0 / self.min_frequency

    def _move(self, dt: float) -> None:
        """First-order lag toward the servo target, time constant lookahead_time (exact step);
        or the asynchronous moveJ's joint-space interpolation."""
        if dt <= 0:
            return
        if self.async_move is not None and self.can_move():
            start, target, t0, duration = self.async_move
            fraction = min(1.0, (self.time + dt - t0) / duration) if duration > 0 else 1.0
            q_old = self.q.copy()
            self.q = start + (target - start) * fraction
            self.qd = (self.q - q_old) / dt
            self.time += dt
            if fraction >= 1.0:
                self.async_move, self.qd = None, np.zeros(6)
                self.async_progress = -2 if self.async_progress == -1 else -1
            return
        if self.servoing and self.can_move() and self.servo_target is not None:
            q_old = self.q.copy()
            decay = math.exp(-dt / self.lookahead_time)
            self.q = self.servo_target + (q_old - self.servo_target) * decay
            self.qd = (self.q - q_old) / dt
        else:
            self.qd = np.zeros(6)
        self.time += dt

    def _stop_program(self) -> None:
        """The script ends: servo mode is gone and the arm brakes to rest (instantly, here)."""
        self.program_running = False
        self.async_move = None
        self._end_servo()

    def _end_servo(self) -> None:
        self.servoing = False
        self.servo_target = None
        self.qd = np.zeros(6)

    def _sample(self) -> dict[str, Any]:
        """One RTDE output packet."""
        t_tcp = dh_forward(self.q)
        t_tcp[:3, 3] += self.tcp_offset * t_tcp[:3, 2]  # the TCP set on the controller
        rotvec = Rotation.from_matrix(t_tcp[:3, :3]).as_rotvec()
        return {
            "actual_q": self.q.tolist(),
            "actual_qd": self.qd.tolist(),
            "actual_TCP_pose": [*t_tcp[:3, 3].tolist(), *rotvec.tolist()],
            "actual_TCP_force": list(self.tcp_wrench),
            "timestamp": self.boot_time + self.time,
            "safety_mode": self.safety_mode,
            "robot_mode": self.robot_mode,
            "protective_stopped": self.protective_stopped,
            "emergency_stopped": self.emergency_stopped,
            "digital_out": list(self.digital_out),
        }

    def _open(self, kind: str, hostname: str, *args: Any) -> None:
        """Constructing an interface: log it, fail like the library on a wrong or dead address."""
        self.calls.append((f"{kind}.__init__", (hostname, *args)))
        if hostname != self.host or not self._connected:
            # The library's message, verbatim (ur_rtde 1.6.5 against a closed port).
            raise RuntimeError(f"Error: Could not connect to: {hostname} at 30004, verify the IP")


class _Interface:
    """Common to the three interfaces: logging, the link, disconnect."""

    kind = ""

    def __init__(self, controller: FakeController, hostname: str, *args: Any) -> None:
        controller._open(self.kind, hostname, *args)
        self.controller = controller
        self.open = True

    def _log(self, name: str, *args: Any) -> None:
        self.controller.calls.append((f"{self.kind}.{name}", args))

    def _require_link(self, name: str) -> None:
        if not (self.open and self.controller.connected):
            raise RuntimeError(f"{self.kind}: not connected to the robot, cannot {name}")

    def isConnected(self) -> bool:
        self._log("isConnected")
        return self.open and self.controller.connected

    def disconnect(self) -> None:
        self._log("disconnect")
        self.open = False


class FakeRTDEControl(_Interface):
    """RTDEControlInterface: uploads the script, servo/move commands, timing, watchdog."""

    kind = "control"

    def __init__(
        self,
        controller: FakeController,
        hostname: str,
        frequency: float = -1.0,
        flags: int = FLAG_UPLOAD_SCRIPT,
    ) -> None:
        super().__init__(controller, hostname, frequency, flags)
        frequency = E_SERIES_FREQUENCY if frequency <= 0 else frequency
        self.period = 1.0 / frequency
        controller.period = self.period
        # FLAG_UPLOAD_SCRIPT sends the script; it starts only on a running, unstopped arm.
        if flags & FLAG_UPLOAD_SCRIPT and controller.accept_script:
            controller.program_running = controller.robot_mode == ROBOT_MODE_RUNNING and (
                controller.safety_mode in (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED)
            )
        controller.min_frequency = None  # a new script has no watchdog

    def _command(self, name: str, *args: Any) -> bool:
        """Log a script command; it is accepted only while the script runs. Like every ur_rtde
        command, it writes the command register the watchdog watches, so it feeds it."""
        self._log(name, *args)
        self._require_link(name)
        if self.controller.program_running:
            self.controller.last_kick = self.controller.time
        return self.controller.program_running

    # timing -------------------------------------------------------------------------------
    def initPeriod(self) -> datetime.timedelta:
        self._log("initPeriod")
        return datetime.timedelta(seconds=self.controller.time)

    def waitPeriod(self, t_start: datetime.timedelta) -> None:
        """Sleep out the period that began at t_start (no time if it is already over)."""
        self._log("waitPeriod", t_start)
        if not isinstance(t_start, datetime.timedelta):
            raise TypeError("waitPeriod(): incompatible function arguments")
        remaining = t_start.total_seconds() + self.period - self.controller.time
        self.controller.advance(max(0.0, remaining))

    # watchdog -----------------------------------------------------------------------------
    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        if not self._command("setWatchdog", min_frequency):
            return False
        self.controller.min_frequency = min_frequency
        self.controller.last_kick = self.controller.time
        return True

    def kickWatchdog(self) -> bool:
        if not self._command("kickWatchdog"):
            return False
        self.controller.last_kick = self.controller.time
        return True

    # motion -------------------------------------------------------------------------------
    def servoJ(
        self,
        q: list[float],
        speed: float,
        acceleration: float,
        time: float,
        lookahead: float,
        gain: float,
    ) -> bool:
        c = self.controller
        if not self._command("servoJ", list(q), speed, acceleration, time, lookahead, gain):
            return False
        if not 0.03 <= lookahead <= 0.2 or not 100 <= gain <= 2000:
            raise ValueError(f"servoJ: lookahead {lookahead} or gain {gain} out of range")
        if not c.can_move():
            return False
        target = np.asarray(q, dtype=float)
        previous = c.servo_target if c.servoing and c.servo_target is not None else c.q
        outside = np.any(target < JOINT_LOWER) or np.any(target > JOINT_UPPER)
        if outside or np.max(np.abs(target - previous)) > c.max_servo_step:
            c.trigger_protective_stop()  # joint limit, or a step the arm cannot follow
            return False
        c.servoing = True
        c.servo_target = target
        c.lookahead_time = lookahead
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        ok = self._command("servoStop", a)
        self.controller._end_servo()
        return ok

    def moveJ(
        self,
        q: list[float],
        speed: float = 1.05,
        acceleration: float = 1.4,
        asynchronous: bool = False,
    ) -> bool:
        """A trapezoidal move: blocking (the clock advances by its duration) or asynchronous
        (returns at once; the motion happens as time passes)."""
        c = self.controller
        if not self._command("moveJ", list(q), speed, acceleration, asynchronous):
            return False
        if not (0 < speed <= JOINT_VELOCITY_MAX and 0 < acceleration <= JOINT_ACCELERATION_MAX):
            raise ValueError(f"moveJ: speed {speed} or acceleration {acceleration} out of range")
        target = np.asarray(q, dtype=float)
        if target.shape != (6,) or np.any(target < JOINT_LOWER) or np.any(target > JOINT_UPPER):
            return False  # the controller refuses a target outside the joint limits
        if not c.can_move():
            return False
        c._end_servo()  # a move command ends servo mode
        distance = float(np.max(np.abs(target - c.q)))
        if distance < speed**2 / acceleration:  # triangle profile
            duration = 2.0 * math.sqrt(distance / acceleration)
        else:
            duration = distance / speed + speed / acceleration
        c.async_move, c.async_progress = (c.q.copy(), target, c.time, duration), 0
        if asynchronous:
            return True
        c.advance(duration)  # blocking: the watchdog keeps watching meanwhile
        return c.program_running and c.async_move is None

    def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> bool:
        """Decelerate out of a moveJ (instantly, here)."""
        ok = self._command("stopJ", a, asynchronous)
        self.controller.async_move = None
        self.controller.qd = np.zeros(6)
        return ok

    def getAsyncOperationProgress(self) -> int:
        self._log("getAsyncOperationProgress")
        self._require_link("getAsyncOperationProgress")
        return self.controller.async_progress

    def triggerProtectiveStop(self) -> bool:
        self._command("triggerProtectiveStop")
        self.controller.trigger_protective_stop()
        return True

    # script -------------------------------------------------------------------------------
    def isProgramRunning(self) -> bool:
        self._log("isProgramRunning")
        self._require_link("isProgramRunning")
        return self.controller.program_running

    def stopScript(self) -> None:
        self._log("stopScript")
        self._require_link("stopScript")
        self.controller._stop_program()


class FakeRTDEReceive(_Interface):
    """RTDEReceiveInterface: non-blocking reads of the controller's latest packet."""

    kind = "receive"

    def _get(self, name: str, key: str) -> Any:
        self._log(name)
        if not self.open:
            raise RuntimeError(f"receive: {name} after disconnect")
        if not self.controller.connected:
            if self.controller.stale_when_disconnected:
                return self.controller._frozen[key]
            raise RuntimeError(f"unable to get state data for specified key: {key}")
        if self.controller.frozen_packets:  # the link is up, but the packets stopped changing
            if not self.controller._frozen:
                self.controller._frozen = self.controller._sample()
            return self.controller._frozen[key]
        return self.controller._sample()[key]

    def getActualQ(self) -> list[float]:
        return self._get("getActualQ", "actual_q")

    def getActualQd(self) -> list[float]:
        return self._get("getActualQd", "actual_qd")

    def getActualTCPPose(self) -> list[float]:
        return self._get("getActualTCPPose", "actual_TCP_pose")

    def getActualTCPForce(self) -> list[float]:
        return self._get("getActualTCPForce", "actual_TCP_force")

    def getTimestamp(self) -> float:
        return self._get("getTimestamp", "timestamp")

    def getSafetyMode(self) -> int:
        return self._get("getSafetyMode", "safety_mode")

    def getRobotMode(self) -> int:
        return self._get("getRobotMode", "robot_mode")

    def isProtectiveStopped(self) -> bool:
        return self._get("isProtectiveStopped", "protective_stopped")

    def isEmergencyStopped(self) -> bool:
        return self._get("isEmergencyStopped", "emergency_stopped")

    def getDigitalOutState(self, output_id: int) -> bool:
        return self._get("getDigitalOutState", "digital_out")[output_id]


class FakeRTDEIO(_Interface):
    """RTDEIOInterface: standard digital outputs (independent of the control script)."""

    kind = "io"

    def setStandardDigitalOut(self, output_id: int, signal_level: bool) -> bool:
        self._log("setStandardDigitalOut", output_id, signal_level)
        self._require_link("setStandardDigitalOut")
        if not 0 <= output_id <= 7:
            raise ValueError(f"standard digital output id must be in [0, 7], got {output_id}")
        self.controller.digital_out[output_id] = bool(signal_level)
        return True


class RtdeHandshakePeer:
    """A TCP peer on 127.0.0.1 that reads RTDE's protocol-version request (5 bytes) and answers
    it with `reply`: b"\\x00\\x04V\\x01" is a controller accepting version 2, b"\\x00\\x04V\\x00"
    one refusing it, None a peer that accepts connections and never says a word (a silent
    controller, or something else on the port). `requests` keeps what each connection sent."""

    def __init__(self, reply: bytes | None, port: int = 0) -> None:
        self.reply = reply
        self.requests: list[bytes] = []
        self._server = socket.socket()
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind(("127.0.0.1", port))
        self._server.listen()
        self.port = self._server.getsockname()[1]
        self._links: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while True:
            try:
                link, _ = self._server.accept()
            except OSError:  # closed
                return
            self._links.append(link)
            link.settimeout(2.0)
            try:
                self.requests.append(link.recv(5))
                if self.reply is not None:
                    link.sendall(self.reply)
            except OSError:
                pass

    def close(self) -> None:
        # shutdown first: it wakes the accept() blocked in the serving thread, which otherwise
        # keeps the port bound after close() (the next peer on it would fail to bind).
        with contextlib.suppress(OSError):
            self._server.shutdown(socket.SHUT_RDWR)
        self._server.close()
        self._thread.join(timeout=2.0)
        for link in self._links:
            link.close()

    def __enter__(self) -> RtdeHandshakePeer:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
