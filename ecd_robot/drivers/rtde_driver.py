"""The real UR5e over ur_rtde 1.6.5: `RTDEReceiveInterface` for state, `RTDEControlInterface` for
servoJ/moveJ and the watchdog, `RTDEIOInterface` for a digital-output gripper.

The library is imported only inside `connect`, so this module (and the tests, which inject the
double in `tests/rtde_double.py`) never needs it. Protective stops are never reset from here: UR
requires a person to acknowledge them (deployment reference §1.3).

What running it through the real ur_rtde 1.6.5 against the controller emulator
(`ecd_robot/emulator/`) confirmed or refuted of this driver's assumptions:
- the watchdog is fed by every package that writes `input_int_register_0` (each servoJ, and
  kickWatchdog's): servoing needs no kick, and `servo_joint` sends none, since a kick right
  behind a servoJ writes 0 over its command id and the script, reading the register once per
  2 ms, can miss that period's target (the double kicked every cycle and could not show it);
  an asynchronous moveJ does need the kicks `move_home` sends (the script's watchdog watches
  while the program runs);
- confirmed: `initPeriod`/`waitPeriod` are host-side timing only (no package on the wire);
- confirmed: a stream that stalls leaves `isConnected()` true and the getters returning the
  last packet for up to 2.5 s (then the receive interface disconnects for good, without a
  reconnect): the controller timestamp is what shows the stall (the safety layer's
  stale-state rule), as `read_state` assumes;
- refuted: that a failed servoJ's cause can be read at once from the receive interface. The
  control stream may show the script stopped a packet before the receive stream shows the
  safety stop that stopped it: `_stop_reason` now looks again for STOP_REASON_SETTLE_S;
  safeguard stops (safety mode 5, which sets neither ur_rtde stop flag) are now named;
- found: `isProgramRunning` is `runtime_state == 2` (not the robot status bits); the
  emergency-stop flag is `safety_status_bits` bit 7 only; the dashboard must answer for the
  control interface to construct; a controller that vanishes under a live control interface
  can abort the whole process (std::terminate on a broken pipe in ur_rtde's thread), which no
  Python code can catch: `disconnect` before the controller goes wherever that is in our hands.
"""

from __future__ import annotations

import logging
import math
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ecd_robot.drivers.base import (
    DriverError,
    ProtectiveStopError,
    RobotState,
    ServoSettings,
    check_joint_target,
)

log = logging.getLogger(__name__)

RTDE_PORT = 30004
FLAG_UPLOAD_SCRIPT = 1  # rtde_control.RTDEControlInterface.FLAG_UPLOAD_SCRIPT, the library default

# getRobotMode numbering (ur_rtde docstring).
ROBOT_MODES = {
    -1: "NO_CONTROLLER",
    0: "DISCONNECTED",
    1: "CONFIRM_SAFETY",
    2: "BOOTING",
    3: "POWER_OFF",
    4: "POWER_ON",
    5: "IDLE",
    6: "BACKDRIVE",
    7: "RUNNING",
    8: "UPDATING_FIRMWARE",
}
ROBOT_MODE_RUNNING = 7

# getSafetyMode numbering: ur_rtde does not document it; these are the RTDE `safety_mode` values
# of UR's RTDE guide (1 NORMAL, 3 PROTECTIVE_STOP, 7 ROBOT_EMERGENCY_STOP as in the reference).
SAFETY_MODES = {
    1: "NORMAL",
    2: "REDUCED",
    3: "PROTECTIVE_STOP",
    4: "RECOVERY",
    5: "SAFEGUARD_STOP",
    6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP",
    8: "VIOLATION",
    9: "FAULT",
    10: "VALIDATE_JOINT_ID",
    11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP",
    13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_REDUCED = 2
SAFETY_MODE_PROTECTIVE_STOP = 3
EMERGENCY_STOP_MODES = (6, 7)  # SYSTEM_ and ROBOT_EMERGENCY_STOP

# pybind11 turns the library's std::runtime_error into RuntimeError and its argument range checks
# (std::range_error, e.g. a servo gain outside [100, 2000]) into ValueError.
LIBRARY_ERRORS = (RuntimeError, ValueError)

PROTECTIVE_STOP_ADVICE = (
    "clear the protective stop on the teach pendant once the cause is understood; "
    "ecd never resets it automatically"
)
CHECK_NETWORK = (
    "check the robot's IP address, that this computer is on the robot's network, that the robot "
    "is powered on, and that the teach pendant is in Remote Control mode"
)


# How long a failed command waits for the receive stream to show why (a few 2 ms packets).
STOP_REASON_SETTLE_S = 0.05


def mode_name(table: dict[int, str], mode: int) -> str:
    return f"{table.get(mode, 'UNKNOWN')} ({mode})"


RTDE_REQUEST_PROTOCOL_VERSION = 86  # 'V': the first package of every RTDE session
RTDE_PROTOCOL_VERSION = 2
HANDSHAKE_TIMEOUT_S = 5.0
CONTROLLER_PORTS = ((29999, "dashboard"), (30001, "primary"), (RTDE_PORT, "RTDE"))


def probe_rtde(
    host: str,
    port: int = RTDE_PORT,
    timeout: float = 2.0,
    handshake_timeout: float = HANDSHAKE_TIMEOUT_S,
) -> None:
    """A TCP connect, then RTDE's protocol-version request, each bounded: a wrong address fails
    within `timeout`, a peer that accepts but never speaks RTDE within `handshake_timeout`.

    Done here, in Python, because ur_rtde's constructors hold the interpreter while they wait
    for the handshake: against a silent peer `ecd robot jog --host` hung with no output, Ctrl-C
    and every other thread included. A peer that answers this request answers theirs."""
    where = f"{host}:{port}"
    try:
        with socket.create_connection((host, port), timeout=timeout) as link:
            _request_protocol_version(link, host, port, handshake_timeout)
    except TimeoutError as exc:
        raise DriverError(
            f"no answer from the robot's RTDE port {where} within {timeout:g} s; {CHECK_NETWORK}"
        ) from exc
    except ConnectionRefusedError as exc:
        raise DriverError(
            f"{where} refused the connection: something answers at {host} but it is "
            f"not a running UR controller's RTDE server; {CHECK_NETWORK}"
        ) from exc
    except OSError as exc:
        raise DriverError(f"cannot reach the robot at {where} ({exc}); {CHECK_NETWORK}") from exc
    except ValueError as exc:  # a name the resolver cannot even encode ("not..a..host")
        raise DriverError(f"{host!r} is not an IP address or host name ({exc})") from exc


def _request_protocol_version(link: socket.socket, host: str, port: int, timeout: float) -> None:
    """Send RTDE's 'V' package (header: uint16 size, uint8 type; payload: uint16 version) and
    read the controller's answer (uint8 accepted), within `timeout` s."""
    link.settimeout(timeout)
    link.sendall(struct.pack(">HBH", 5, RTDE_REQUEST_PROTOCOL_VERSION, RTDE_PROTOCOL_VERSION))
    reply = b""
    try:
        while len(reply) < 4:
            chunk = link.recv(4 - len(reply))
            if not chunk:
                break
            reply += chunk
    except TimeoutError:
        raise DriverError(
            f"{host}:{port} accepted the connection but did not answer RTDE's protocol request "
            f"within {timeout:g} s ({answering_ports(host)}); it is not a UR controller's RTDE "
            "server, or RTDE is disabled in the controller's security settings"
        ) from None
    _size, kind, accepted = struct.unpack(">HBB", reply) if len(reply) == 4 else (0, 0, 0)
    if len(reply) < 4 or kind != RTDE_REQUEST_PROTOCOL_VERSION:
        raise DriverError(
            f"{host}:{port} answered, but not in RTDE (got {reply!r}); it is not a UR "
            "controller's RTDE server"
        )
    if not accepted:
        raise DriverError(
            f"the controller at {host} refused RTDE protocol version {RTDE_PROTOCOL_VERSION}, "
            "which ur_rtde speaks: its software is older than ur_rtde supports"
        )


def answering_ports(
    host: str, ports: tuple[tuple[int, str], ...] = CONTROLLER_PORTS, timeout: float = 0.5
) -> str:
    """Which of the controller's well-known ports accept a TCP connection, in words: what a
    silent handshake's message says answered and what did not."""
    states = []
    for port, name in ports:
        try:
            with socket.create_connection((host, port), timeout=timeout):
                states.append(f"{name} {port} answered")
        except (OSError, ValueError):
            states.append(f"{name} {port} did not")
    return ", ".join(states)


class RtdePoseReader:
    """Only RTDE's receive interface: the arm's TCP pose, with no control script uploaded, so
    the arm stays free for freedrive or the pendant (camera calibration by hand)."""

    def __init__(self, host: str, receive_factory: Callable[..., Any] | None = None) -> None:
        if receive_factory is None:
            probe_rtde(host)
            try:
                import rtde_receive
            except ImportError as exc:
                raise DriverError(f"ur_rtde is not installed ({exc})") from exc
            receive_factory = rtde_receive.RTDEReceiveInterface
        try:
            self._receive = receive_factory(host)
        except LIBRARY_ERRORS as exc:
            raise DriverError(
                f"could not open RTDE receive on {host}: {exc}; {CHECK_NETWORK}"
            ) from exc
        self.host = host

    def tcp_pose(self) -> np.ndarray:
        """T_base_tcp (4x4) as the controller reports it (its TCP setting applied)."""
        return pose_to_matrix(self._receive.getActualTCPPose())

    def close(self) -> None:
        self._receive.disconnect()


def pose_to_matrix(pose: list[float] | np.ndarray) -> np.ndarray:
    """UR pose (x, y, z, rx, ry, rz; rotation as an axis-angle vector) as a 4x4 transform."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (6,):
        raise DriverError(f"TCP pose from the robot must have 6 values, got shape {pose.shape}")
    r = pose[3:]
    theta = float(np.linalg.norm(r))
    k = r / theta if theta > 1e-12 else r
    skew = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    t = np.eye(4)
    if theta > 1e-12:  # Rodrigues' formula
        t[:3, :3] += math.sin(theta) * skew + (1.0 - math.cos(theta)) * (skew @ skew)
    else:  # first order is exact to machine precision here
        t[:3, :3] += skew
    t[:3, 3] = pose[:3]
    return t


class RtdeUR5eDriver:
    """`RobotDriver` for a UR5e (e-Series) controller over ur_rtde."""

    def __init__(
        self,
        host: str,
        settings: ServoSettings = ServoSettings(),  # noqa: B008 - frozen, so sharing is safe
        *,
        port: int = RTDE_PORT,
        watchdog_hz: float = 20.0,
        connect_timeout: float = 2.0,
        gripper_output: int | None = 0,
        gripper_close_time: float = 0.5,
        program_check_every: int = 50,
        probe: bool | None = None,
        control_flags: int = FLAG_UPLOAD_SCRIPT,
        control_factory: Callable[..., Any] | None = None,
        receive_factory: Callable[..., Any] | None = None,
        io_factory: Callable[..., Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """`port` is only the reachability probe's (ur_rtde always uses 30004); `probe=None`
        probes only when the real library is used (no factory injected)."""
        if not watchdog_hz > 0:
            raise DriverError(f"watchdog_hz must be positive, got {watchdog_hz}")
        if not (math.isfinite(gripper_close_time) and gripper_close_time >= 0):
            raise DriverError(
                f"gripper_close_time must be a non-negative number of seconds, got "
                f"{gripper_close_time}"
            )
        if program_check_every < 1:
            raise DriverError(f"program_check_every must be >= 1, got {program_check_every}")
        self.host = host
        self.settings = settings
        self.port = port
        self.watchdog_hz = watchdog_hz
        self.connect_timeout = connect_timeout
        self.gripper_output = gripper_output
        # A digital-output gripper reports nothing back, so it counts as closing for this long
        # after the close command (its rated closing time; measure yours).
        self.gripper_close_time = gripper_close_time
        self.program_check_every = program_check_every
        self.control_flags = control_flags
        injected = control_factory or receive_factory or io_factory
        self.probe = probe if probe is not None else not injected
        self._factories = (control_factory, receive_factory, io_factory)
        self._clock = clock
        self._control: Any = None
        self._receive: Any = None
        self._io: Any = None
        self._last_state: RobotState | None = None
        self._reads = 0
        self._program_running = False
        self._servoing = False
        self._watchdog_armed = False
        self._gripper_closed = False
        self._gripper_closed_at = -math.inf  # host time of the last close command

    # -- connection -------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._receive is not None and self._control is not None

    def connect(self) -> None:
        """Probe, open receive, check modes, open control (no-op if open); the watchdog is
        armed by the first motion command."""
        if self.connected:
            return
        if self.probe:
            self._probe()
        control_factory, receive_factory, _ = self._default_factories()
        try:
            self._receive = self._call(
                receive_factory,
                self.host,
                what="open the RTDE receive interface",
                hint=CHECK_NETWORK,
            )
            self._check_modes()
            self._control = self._call(
                control_factory,
                self.host,
                1.0 / self.settings.period,  # waitPeriod paces one period of this frequency
                self.control_flags,
                what="start the ur_rtde control script",
                hint=CHECK_NETWORK + ", and that no other program or popup holds the controller",
            )
            self._check_program("after uploading the ur_rtde control script")
            # The watchdog is armed by the first motion command (`_arm_watchdog`), not here:
            # armed at construction (ur_rtde's advice), any pause of the host before the first
            # cycle stopped the script (seen against the emulator: building the control stack
            # after connect took longer than 1/20 s, and the first servoJ was refused).
            self._watchdog_armed = False
            self._program_running = True
            self.read_state()
        except BaseException:
            self._teardown()
            raise

    def _probe(self) -> None:
        probe_rtde(self.host, self.port, self.connect_timeout)

    def _default_factories(
        self,
    ) -> tuple[Callable[..., Any], Callable[..., Any], Callable[..., Any]]:
        control, receive, io = self._factories
        if control and receive and io:
            return control, receive, io
        try:  # lazily, so that importing this module never needs ur_rtde
            import rtde_control
            import rtde_io
            import rtde_receive
        except ImportError as exc:
            raise DriverError(
                f"ur_rtde is not installed ({exc}); install `ur_rtde==1.6.5` to drive the real arm"
            ) from exc
        return (
            control or rtde_control.RTDEControlInterface,
            receive or rtde_receive.RTDEReceiveInterface,
            io or rtde_io.RTDEIOInterface,
        )

    def _call(self, fn: Callable[..., Any], *args: Any, what: str, hint: str = "") -> Any:
        """Call into ur_rtde, turning its exceptions into a DriverError naming the host."""
        try:
            return fn(*args)
        except LIBRARY_ERRORS as exc:
            hint = f"; {hint}" if hint else ""
            raise DriverError(f"could not {what} on the robot at {self.host}: {exc}{hint}") from exc

    def _check_modes(self) -> None:
        """Refuse a robot that is e-stopped, protective-stopped, not RUNNING or not NORMAL."""
        receive = self._receive
        e_stop = self._call(receive.isEmergencyStopped, what="read the emergency-stop state")
        p_stop = self._call(receive.isProtectiveStopped, what="read the protective-stop state")
        robot_mode = self._call(receive.getRobotMode, what="read the robot mode")
        safety_mode = self._call(receive.getSafetyMode, what="read the safety mode")
        modes = (
            f"robot mode {mode_name(ROBOT_MODES, robot_mode)}, "
            f"safety mode {mode_name(SAFETY_MODES, safety_mode)}"
        )
        if e_stop:
            raise DriverError(
                f"robot at {self.host} is emergency-stopped ({modes}); release the emergency stop, "
                "then power on and release the brakes on the teach pendant"
            )
        if p_stop or safety_mode == SAFETY_MODE_PROTECTIVE_STOP:
            raise ProtectiveStopError(
                f"robot at {self.host} is protective-stopped ({modes}); {PROTECTIVE_STOP_ADVICE}"
            )
        if robot_mode != ROBOT_MODE_RUNNING:
            raise DriverError(
                f"robot at {self.host} is not ready: {modes}, expected RUNNING (7); power it on "
                "and release the brakes on the teach pendant"
            )
        if safety_mode != SAFETY_MODE_NORMAL:
            raise DriverError(
                f"robot at {self.host} is not in NORMAL safety mode ({modes}); resolve it on the "
                "teach pendant"
            )

    def _check_program(self, when: str) -> None:
        if not self._call(self._control.isProgramRunning, what="ask whether the script runs"):
            raise DriverError(
                f"the ur_rtde control script is not running on the robot at {self.host} {when}; "
                "check that the teach pendant is in Remote Control mode, that no other program or "
                "popup holds the controller, and look at the pendant's log"
            )

    # -- state ------------------------------------------------------------------------------

    def now(self) -> float:
        """The host clock: servo timing is paced host-side by initPeriod/waitPeriod."""
        return self._clock()

    def read_state(self) -> RobotState:
        """One sample from the receive interface's latest packet (non-blocking reads)."""
        receive = self._require_receive()
        # The getters return the last cached packet even after the link died; isConnected tells.
        if not self._call(receive.isConnected, what="check the RTDE connection"):
            raise DriverError(self._lost_link_message())
        try:
            q, qd = receive.getActualQ(), receive.getActualQd()
            pose, controller_time = receive.getActualTCPPose(), receive.getTimestamp()
            wrench = receive.getActualTCPForce()
            p_stop, e_stop = receive.isProtectiveStopped(), receive.isEmergencyStopped()
            safety_mode, robot_mode = receive.getSafetyMode(), receive.getRobotMode()
        except LIBRARY_ERRORS as exc:
            raise DriverError(f"{self._lost_link_message()} ({exc})") from exc
        self._reads += 1
        host_time = self.now()
        # isProgramRunning goes through the control interface (an RPC), so only every N reads.
        if self._reads % self.program_check_every == 0:
            self._program_running = bool(
                self._call(self._require_control().isProgramRunning, what="poll the script")
            )
        state = RobotState(
            # The controller's own clock: a frozen packet stream keeps it still, which is how
            # the safety layer notices one (the host clock would move on regardless).
            timestamp=float(controller_time),
            q=self._six(q, "joint positions"),
            qd=self._six(qd, "joint velocities"),
            tcp_pose=pose_to_matrix(pose),
            tcp_force=self._six(wrench, "the TCP wrench")[:3],
            gripper_closed=self._gripper_closed,
            gripper_closing=self._gripper_closed
            and host_time - self._gripper_closed_at < self.gripper_close_time,
            protective_stop=bool(p_stop),
            emergency_stop=bool(e_stop),
            program_running=self._program_running,
            fault=self._fault(int(safety_mode), int(robot_mode)),
            extra={
                "host_time": host_time,
                "safety_mode": int(safety_mode),
                "robot_mode": int(robot_mode),
            },
        )
        self._last_state = state
        return state

    @staticmethod
    def _fault(safety_mode: int, robot_mode: int) -> str | None:
        """Safety modes other than NORMAL/REDUCED (protective and emergency stops have their own
        flags) and robot modes other than RUNNING forbid streaming."""
        stops = (SAFETY_MODE_PROTECTIVE_STOP, *EMERGENCY_STOP_MODES)
        if safety_mode not in (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED, *stops):
            return f"safety mode {mode_name(SAFETY_MODES, safety_mode)}"
        if robot_mode != ROBOT_MODE_RUNNING:
            return f"robot mode {mode_name(ROBOT_MODES, robot_mode)}"
        return None

    @staticmethod
    def _six(values: list[float], what: str) -> np.ndarray:
        array = np.asarray(values, dtype=float)
        if array.shape != (6,):  # ur_rtde returns an empty list before the first packet
            raise DriverError(f"robot sent {what} of shape {array.shape}, expected (6,)")
        return array

    def _lost_link_message(self) -> str:
        return (
            f"lost the RTDE connection to the robot at {self.host}; if it was servoing, the "
            f"controller's {self.watchdog_hz:g} Hz watchdog stops it; {CHECK_NETWORK}"
        )

    # -- motion -----------------------------------------------------------------------------

    def _arm_watchdog(self, control: Any) -> None:
        """The dead-man switch, before the first motion command of a connection: from then on
        the script stops whenever no command or kick arrives for 1/watchdog_hz s."""
        if self._watchdog_armed:
            return
        try:
            ok = control.setWatchdog(self.watchdog_hz)
        except LIBRARY_ERRORS as exc:
            raise self._servo_failed(f"setWatchdog({self.watchdog_hz:g}) raised {exc}") from exc
        if not ok:
            raise self._servo_failed(f"setWatchdog({self.watchdog_hz:g}) returned False")
        self._watchdog_armed = True

    def servo_joint(self, q: np.ndarray) -> None:
        """servoJ one target and wait out the rest of the period (initPeriod/waitPeriod)."""
        q = check_joint_target(q)
        control = self._require_control()
        self._refuse_if_protective_stopped("stream servo targets")
        self._arm_watchdog(control)
        s = self.settings
        try:
            t_start = control.initPeriod()
            ok = control.servoJ(q.tolist(), 0.0, 0.0, s.period, s.lookahead_time, s.gain)
        except LIBRARY_ERRORS as exc:
            raise self._servo_failed(f"servoJ raised {exc}") from exc
        if not ok:
            raise self._servo_failed("servoJ returned False")
        self._servoing = True
        # No kick here: servoJ's own package writes the register the watchdog watches, and a
        # kick (which writes 0 there) sent right behind it can overwrite the servoJ's command
        # id before the script's 2 ms loop reads it, losing that period's target.
        try:
            control.waitPeriod(t_start)
        except LIBRARY_ERRORS as exc:
            raise self._servo_failed(f"the servo cycle raised {exc}") from exc

    def idle(self) -> None:
        """One period without a new target: the script's servo thread holds the last one."""
        control = self._require_control()
        self._refuse_if_protective_stopped("hold the servo target")
        try:
            t_start = control.initPeriod()
            # Still kick: idling is deliberate, and a stalled host still trips the watchdog.
            ok = control.kickWatchdog()
        except LIBRARY_ERRORS as exc:
            raise self._servo_failed(f"kickWatchdog raised {exc}") from exc
        if not ok:
            raise self._servo_failed("kickWatchdog returned False")
        try:
            control.waitPeriod(t_start)
        except LIBRARY_ERRORS as exc:
            raise self._servo_failed(f"waitPeriod raised {exc}") from exc

    def _servo_failed(self, detail: str) -> DriverError:
        """Leave servo mode, then explain why the controller stopped accepting targets."""
        self._program_running = False
        self._servoing = False
        try:
            self._control.servoStop()
        except LIBRARY_ERRORS as exc:  # the reason below matters more than this
            log.warning("servoStop after a failed servoJ also failed: %s", exc)
        why, error = self._stop_reason()
        return error(f"the controller stopped accepting servo commands ({detail}); {why}")

    def _stop_reason(self) -> tuple[str, type[DriverError]]:
        """Why the controller no longer moves, from the receive interface's packets.

        The control and receive interfaces are two RTDE streams: the control side can see the
        script stop (runtime state) a packet before the receive side shows the safety stop
        that stopped it (seen against the emulator: an emergency stop reported as "the script
        is no longer running"). So a missing stop flag is looked for again for up to
        STOP_REASON_SETTLE_S before the script is blamed."""
        deadline = time.monotonic() + STOP_REASON_SETTLE_S
        try:
            while True:
                if self._receive.isProtectiveStopped():
                    return (
                        f"the robot is protective-stopped; {PROTECTIVE_STOP_ADVICE}",
                        ProtectiveStopError,
                    )
                if self._receive.isEmergencyStopped():
                    return (
                        "the robot is emergency-stopped; release it and restart the arm",
                        DriverError,
                    )
                mode = int(self._receive.getSafetyMode())
                if mode not in (SAFETY_MODE_NORMAL, SAFETY_MODE_REDUCED):
                    return (
                        f"the controller is in safety mode {mode_name(SAFETY_MODES, mode)}; "
                        "clear its cause (a safeguard input, a fault) on the robot's side",
                        DriverError,
                    )
                if not self._receive.isConnected() or time.monotonic() >= deadline:
                    break
                time.sleep(0.004)
            if not self._receive.isConnected():
                return self._lost_link_message(), DriverError
            if not self._control.isProgramRunning():
                return (
                    "the ur_rtde control script is no longer running: the watchdog fires when "
                    f"no kick arrives for 1/{self.watchdog_hz:g} s, or the program was stopped on "
                    "the pendant; disconnect and connect again to restart it"
                ), DriverError
        except LIBRARY_ERRORS as exc:
            return f"{self._lost_link_message()} ({exc})", DriverError
        return "see the teach pendant's log", DriverError

    def _refuse_if_protective_stopped(self, action: str) -> None:
        if self._last_state is not None and self._last_state.protective_stop:
            raise ProtectiveStopError(
                f"will not {action}: the robot at {self.host} is protective-stopped; "
                f"{PROTECTIVE_STOP_ADVICE}"
            )

    def move_home(
        self, q_home: np.ndarray, *, speed: float = 0.5, acceleration: float = 0.5
    ) -> None:
        """moveJ to q_home, slow by default (rad/s, rad/s²); blocks until there.

        The move is started asynchronously and the watchdog kicked while it runs: the script's
        watchdog watches whenever the program runs, so a blocking moveJ of a few seconds
        would trip it."""
        q_home = check_joint_target(q_home)
        control = self._require_control()
        self._refuse_if_protective_stopped("move home")
        self._arm_watchdog(control)
        if self._servoing:  # leave servo mode first so the script runs the move cleanly
            self.stop()
        args = (q_home.tolist(), speed, acceleration, True)
        if not self._call(control.moveJ, *args, what="start moveJ home"):
            raise DriverError(
                f"the robot at {self.host} refused moveJ home: {self._stop_reason()[0]}"
            )
        # Upper bound of the planned duration (trapezoid on the leading joint), plus slack.
        state = self.read_state()
        distance = float(np.abs(q_home - state.q).max())
        deadline = self.now() + distance / speed + speed / acceleration + 5.0
        while True:
            t_start = control.initPeriod()
            self._call(control.kickWatchdog, what="kick the watchdog")
            control.waitPeriod(t_start)
            state = self.read_state()
            if state.protective_stop or state.emergency_stop:
                raise self._servo_failed("the robot stopped during moveJ home")
            done = self._call(control.getAsyncOperationProgress, what="poll moveJ") < 0
            if done and float(np.abs(state.q - q_home).max()) < 1e-3:
                return
            if done or self.now() > deadline:
                self._call(control.stopJ, 2.0, what="stop moveJ home")
                raise DriverError(
                    f"moveJ to {np.round(q_home, 4).tolist()} did not complete on the robot at "
                    f"{self.host} (at {np.round(state.q, 4).tolist()}): {self._stop_reason()[0]}"
                )

    def set_gripper(self, closed: bool) -> None:
        """Drive the gripper's standard digital output (opening the IO interface on first use)."""
        if self.gripper_output is None:
            raise DriverError(
                "no gripper is configured (gripper_output=None); set the standard digital output "
                "that drives it"
            )
        self._require_receive()
        if self._io is None:
            io_factory = self._default_factories()[2]
            self._io = self._call(io_factory, self.host, what="open the RTDE IO interface")
        ok = self._call(
            self._io.setStandardDigitalOut,
            self.gripper_output,
            bool(closed),
            what="set the gripper",
        )
        if not ok:
            raise DriverError(
                f"robot at {self.host} refused to set digital output {self.gripper_output}"
            )
        if closed and not self._gripper_closed:
            self._gripper_closed_at = self.now()
        self._gripper_closed = bool(closed)

    # -- shutdown ---------------------------------------------------------------------------

    def stop(self) -> None:
        """servoStop; safe when never connected and when called again."""
        self._servoing = False
        if self._control is None:
            return
        # A False return means the script is not running, so the controller already stopped the arm.
        self._call(self._control.servoStop, what="servoStop")

    def disconnect(self) -> None:
        """stop, end the control script, close every interface; safe to call again."""
        if self._control is None and self._receive is None and self._io is None:
            return
        error: DriverError | None = None
        try:
            self.stop()
        except DriverError as exc:
            error = exc
        error = self._teardown() or error
        if error is not None:
            raise error

    def _teardown(self) -> DriverError | None:
        """Best effort: stopScript and close every open interface; returns the first failure."""
        control, receive, io = self._control, self._receive, self._io
        self._control = self._receive = self._io = None
        self._program_running = self._servoing = self._watchdog_armed = False
        steps = []
        if control is not None:
            steps += [(control.stopScript, "stopScript"), (control.disconnect, "close control")]
        if io is not None:
            steps.append((io.disconnect, "close IO"))
        if receive is not None:
            steps.append((receive.disconnect, "close receive"))
        first: DriverError | None = None
        for fn, what in steps:
            try:
                self._call(fn, what=what)
            except DriverError as exc:
                log.warning("%s", exc)
                first = first or exc
        return first

    def _require_receive(self) -> Any:
        if self._receive is None:
            raise DriverError(
                f"not connected to the robot at {self.host}; call connect() or use `with`"
            )
        return self._receive

    def _require_control(self) -> Any:
        self._require_receive()
        return self._control

    def __enter__(self) -> RtdeUR5eDriver:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        """Always stop then disconnect; a cleanup error is raised only if the block succeeded."""
        errors = []
        for step in (self.stop, self.disconnect):
            try:
                step()
            except DriverError as error:
                errors.append(error)
        if errors and exc[0] is None:
            raise errors[0]
        for error in errors:
            log.warning("while leaving the driver after an error: %s", error)
