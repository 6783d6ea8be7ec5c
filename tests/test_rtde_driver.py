"""RtdeUR5eDriver against the ur_rtde double (tests/rtde_double.py): connect checks, streaming,
watchdog, protective stop, cleanup, lost link, malformed targets, gripper; and the TCP probe."""

from __future__ import annotations

import re
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import wait_for
from rtde_double import (
    ROBOT_MODE_IDLE,
    ROBOT_MODE_POWER_OFF,
    SAFETY_MODE_PROTECTIVE_STOP,
    SAFETY_MODE_REDUCED,
    FakeController,
    RtdeHandshakePeer,
)
from rtde_double import rtde_driver_for as make_driver

from ecd_robot.drivers.base import DriverError, ProtectiveStopError, RobotDriver, ServoSettings
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver, answering_ports, probe_rtde
from ecd_robot.robot.kinematics import HOME_Q, dh_forward, tcp_from_tool0

MODE_CHECKS = {
    "receive.getRobotMode",
    "receive.getSafetyMode",
    "receive.isProtectiveStopped",
    "receive.isEmergencyStopped",
}


@pytest.fixture
def robot() -> FakeController:
    return FakeController()


@pytest.fixture
def driver(robot: FakeController):
    d = make_driver(robot)
    d.connect()
    yield d
    d.stop()
    d.disconnect()


def calls_after(robot: FakeController, mark: int) -> list[str]:
    return [name for name, _ in robot.calls[mark:]]


def free_port() -> int:
    """A local port with nothing listening (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# -- connect ----------------------------------------------------------------------------------


def test_connect_sequence(robot: FakeController) -> None:
    d = make_driver(robot)
    assert isinstance(d, RobotDriver)
    assert d.probe is False  # injected factories: no socket probe
    d.connect()
    names = robot.names()
    assert names[0] == "receive.__init__"
    control_init = names.index("control.__init__")
    assert set(names[1:control_init]) >= MODE_CHECKS
    assert names[control_init + 1] == "control.isProgramRunning"
    assert robot.calls[control_init][1] == (robot.host, 500.0, 1)  # 1/period Hz, upload flag
    # The watchdog waits for the first motion command: a pause before it is no fault.
    assert "control.setWatchdog" not in names and robot.program_running
    assert d.connected
    robot.advance(0.5)  # the host builds its control stack: 10 watchdog windows
    assert robot.program_running
    mark = len(robot.calls)
    d.servo_joint(d.read_state().q)
    moved = calls_after(robot, mark)
    assert moved.index("control.setWatchdog") < moved.index("control.servoJ")
    assert robot.min_frequency == 20.0
    d.servo_joint(d.read_state().q)
    assert robot.names().count("control.setWatchdog") == 1  # once per connection


@pytest.mark.parametrize(
    ("setup", "error", "words"),
    [
        (lambda r: setattr(r, "robot_mode", ROBOT_MODE_POWER_OFF), DriverError, "POWER_OFF (3)"),
        (lambda r: setattr(r, "robot_mode", ROBOT_MODE_IDLE), DriverError, "IDLE (5)"),
        (lambda r: r.trigger_protective_stop(), ProtectiveStopError, "never resets"),
        (lambda r: r.emergency_stop(), DriverError, "emergency-stopped"),
        (lambda r: setattr(r, "safety_mode", SAFETY_MODE_REDUCED), DriverError, "NORMAL"),
        (lambda r: setattr(r, "accept_script", False), DriverError, "script is not running"),
    ],
    ids=["power-off", "idle", "protective-stop", "e-stop", "reduced", "no-program"],
)
def test_connect_refuses(robot: FakeController, setup, error, words) -> None:
    setup(robot)
    d = make_driver(robot)
    with pytest.raises(error, match=re.escape(words)) as info:
        d.connect()
    assert robot.host in str(info.value)
    if words == "emergency-stopped":
        assert not isinstance(info.value, ProtectiveStopError)
    assert not d.connected and "receive.disconnect" in robot.names()  # nothing left open
    if "script" not in words:
        assert "control.__init__" not in robot.names()  # refused before uploading the script


def test_connect_wraps_library_errors(robot: FakeController) -> None:
    d = RtdeUR5eDriver(
        "10.0.0.99",
        receive_factory=robot.receive_factory,
        control_factory=robot.control_factory,
        io_factory=robot.io_factory,
    )
    with pytest.raises(DriverError, match=r"10\.0\.0\.99.*Could not connect"):
        d.connect()


def test_probe_refused_port_is_fast_and_clear() -> None:
    port = free_port()
    d = RtdeUR5eDriver("127.0.0.1", port=port)
    assert d.probe is True  # the real library: probe first
    start = time.monotonic()
    with pytest.raises(DriverError, match=rf"127\.0\.0\.1:{port}.*IP address") as info:
        d.connect()
    assert time.monotonic() - start < 3.0
    assert "powered on" in str(info.value) and "Remote Control" in str(info.value)


def test_probe_unroutable_address_times_out() -> None:
    d = RtdeUR5eDriver("192.0.2.1", connect_timeout=0.5)  # TEST-NET-1: nothing answers
    start = time.monotonic()
    with pytest.raises(DriverError, match=r"192\.0\.2\.1:30004"):
        d.connect()
    assert time.monotonic() - start < 3.0  # a behaviour check, not a benchmark


@pytest.mark.parametrize(
    "reply, words",
    [
        (None, r"did not answer RTDE's protocol request within 0\.3 s"),  # silent
        (b"\x00\x04V\x00", r"refused RTDE protocol version 2"),
        (b"HTTP/1.1 400 Bad Request\r\n", r"answered, but not in RTDE"),
    ],
)
def test_the_probe_bounds_and_names_a_peer_that_does_not_speak_rtde(reply, words) -> None:
    with RtdeHandshakePeer(reply) as peer:
        start = time.monotonic()
        with pytest.raises(DriverError, match=words):
            probe_rtde("127.0.0.1", peer.port, timeout=1.0, handshake_timeout=0.3)
        assert time.monotonic() - start < 3.0  # a behaviour check, not a benchmark
        # A silent peer's thread may record the request after the probe has given up on it.
        wait_for(lambda: peer.requests, timeout=2.0)
        assert peer.requests == [b"\x00\x05V\x00\x02"]  # RTDE's 'V' package, version 2


def test_the_probe_passes_a_controller_that_accepts_the_protocol() -> None:
    with RtdeHandshakePeer(b"\x00\x04V\x01") as peer:
        probe_rtde("127.0.0.1", peer.port, timeout=1.0, handshake_timeout=1.0)
        assert peer.requests == [b"\x00\x05V\x00\x02"]


def test_what_answered_names_each_port() -> None:
    closed = free_port()
    with RtdeHandshakePeer(None) as peer:
        words = answering_ports("127.0.0.1", ((peer.port, "dashboard"), (closed, "RTDE")))
    assert words == f"dashboard {peer.port} answered, RTDE {closed} did not"


def test_real_library_errors_are_wrapped() -> None:
    with socket.socket() as s:
        s.settimeout(0.2)
        if s.connect_ex(("127.0.0.1", 30004)) == 0:
            pytest.skip("something (URSim?) listens on 127.0.0.1:30004")
    d = RtdeUR5eDriver("127.0.0.1", probe=False)  # straight into ur_rtde (or its absence)
    with pytest.raises(DriverError, match=r"127\.0\.0\.1"):
        d.connect()


def test_import_does_not_need_ur_rtde() -> None:
    code = (
        "import sys, ecd_robot.drivers.rtde_driver; "
        "assert not {'rtde_control', 'rtde_receive', 'rtde_io'} & set(sys.modules)"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# -- state and streaming ----------------------------------------------------------------------


def test_read_state(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    rng = np.random.default_rng(0)
    for q in (np.array(HOME_Q), rng.uniform(-np.pi, np.pi, 6)):
        robot.q = q
        robot.time += 0.5
        state = driver.read_state()
        np.testing.assert_allclose(state.q, q)
        np.testing.assert_allclose(state.tcp_pose, tcp_from_tool0(dh_forward(q)), atol=1e-9)
        assert state.timestamp == pytest.approx(robot.boot_time + robot.time)  # controller clock
        assert state.extra["host_time"] == robot.time
        assert state.extra["safety_mode"] == 1 and state.extra["robot_mode"] == 7
        assert not state.stopped


def test_program_running_polled_every_n_reads(robot: FakeController) -> None:
    d = make_driver(robot, program_check_every=5)
    d.connect()
    mark = len(robot.calls)
    for _ in range(10):
        d.read_state()
    assert calls_after(robot, mark).count("control.isProgramRunning") == 2


def test_servo_cycle_and_tracking(robot: FakeController) -> None:
    settings = ServoSettings(period=0.002, lookahead_time=0.05, gain=500.0)
    d = make_driver(robot, settings=settings)
    d.connect()
    q0 = d.read_state().q
    mark, t0 = len(robot.calls), robot.time
    d.servo_joint(q0)
    assert calls_after(robot, mark) == [
        "control.setWatchdog",  # the first motion command of a connection arms it
        "control.initPeriod",
        "control.servoJ",  # no kick behind it: it would overwrite the servoJ's command id
        "control.waitPeriod",
    ]
    assert robot.calls[mark + 2][1] == (q0.tolist(), 0.0, 0.0, 0.002, 0.05, 500.0)
    assert robot.time == pytest.approx(t0 + 0.002)  # waitPeriod paced one period

    offset = np.array([0.1, -0.1, 0.05, 0.0, 0.08, -0.05])
    for s in np.linspace(0.0, 1.0, 51):  # ramp in steps well below the jump threshold
        d.servo_joint(q0 + s * offset)
    lagging = d.read_state()
    assert np.max(np.abs(lagging.q - (q0 + offset))) > 1e-3  # servoJ lags its target
    assert np.linalg.norm(lagging.qd) > 0
    for _ in range(400):  # 0.8 s = 16 lookahead times
        d.servo_joint(q0 + offset)
    state = d.read_state()
    np.testing.assert_allclose(state.q, q0 + offset, atol=1e-4)
    np.testing.assert_allclose(state.qd, 0.0, atol=1e-2)
    assert robot.program_running  # kicked every cycle, so the watchdog never fired
    d.disconnect()


def test_idle_holds_the_last_target(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    q0 = driver.read_state().q
    target = q0 + 0.04
    driver.servo_joint(target)
    mark = len(robot.calls)
    driver.idle()
    assert calls_after(robot, mark) == [
        "control.initPeriod",
        "control.kickWatchdog",
        "control.waitPeriod",
    ]
    for _ in range(500):  # 1 s, far past the 50 ms watchdog window: kicked, so still running
        driver.idle()
    assert robot.program_running
    np.testing.assert_allclose(driver.read_state().q, target, atol=1e-4)
    robot.program_running = False  # someone stops the program on the pendant
    with pytest.raises(DriverError, match="no longer running"):
        driver.idle()


def test_watchdog_stops_the_program(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    q = driver.read_state().q
    driver.servo_joint(q)
    robot.advance(0.1)  # longer than 1/20 Hz without a kick: the host loop "stalled"
    assert not robot.program_running
    mark = len(robot.calls)
    with pytest.raises(DriverError, match="watchdog") as info:
        driver.servo_joint(q)
    assert "stopped accepting servo commands" in str(info.value)
    assert "control.servoStop" in calls_after(robot, mark)


def test_protective_stop_is_never_reset(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    q = driver.read_state().q
    driver.servo_joint(q)
    robot.trigger_protective_stop()
    state = driver.read_state()
    assert state.protective_stop and state.stopped
    servo_calls = robot.names().count("control.servoJ")
    with pytest.raises(ProtectiveStopError, match="never resets"):
        driver.servo_joint(q)
    with pytest.raises(ProtectiveStopError):
        driver.move_home(q)
    assert robot.names().count("control.servoJ") == servo_calls  # refused before sending
    for _ in range(100):
        robot.advance(0.05)
        assert driver.read_state().protective_stop
    assert robot.safety_mode == SAFETY_MODE_PROTECTIVE_STOP
    assert not any("unlock" in n.lower() or "reupload" in n.lower() for n in robot.names())
    # Only a person clears it; the script stays down until a reconnect restarts it.
    robot.unlock_protective_stop()
    assert not driver.read_state().protective_stop
    with pytest.raises(DriverError, match="no longer running"):
        driver.servo_joint(q)


def test_impossible_step_protective_stops(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    q = driver.read_state().q
    driver.servo_joint(q)
    mark = len(robot.calls)
    with pytest.raises(ProtectiveStopError, match="protective-stopped"):
        driver.servo_joint(q + 0.2)  # 0.2 rad in one 2 ms period
    assert "control.servoStop" in calls_after(robot, mark)
    assert driver.read_state().protective_stop


# -- cleanup and failures ---------------------------------------------------------------------


def test_exception_in_with_block_stops_and_disconnects(robot: FakeController) -> None:
    with pytest.raises(ZeroDivisionError), make_driver(robot) as d:
        d.servo_joint(d.read_state().q)
        mark = len(robot.calls)
        _ = 1 / 0
    after = calls_after(robot, mark)
    for name in ("control.servoStop", "control.stopScript", "control.disconnect"):
        assert name in after
    assert after.index("control.servoStop") < after.index("control.stopScript")
    assert "receive.disconnect" in after
    assert not robot.program_running and not d.connected
    mark = len(robot.calls)
    d.stop()
    d.disconnect()  # idempotent: nothing more is sent
    assert calls_after(robot, mark) == []


def test_stop_before_connect_is_harmless() -> None:
    d = RtdeUR5eDriver("192.168.1.10")
    d.stop()
    d.disconnect()
    with pytest.raises(DriverError, match="not connected"):
        d.read_state()


def test_lost_link_mid_motion(robot: FakeController) -> None:
    with (
        pytest.raises(DriverError, match="lost the RTDE connection") as info,
        make_driver(robot) as d,
    ):
        q = d.read_state().q
        for _ in range(5):
            d.servo_joint(q)
        robot.connected = False
        d.read_state()
    assert robot.host in str(info.value)
    assert "servoStop" not in str(info.value)  # cleanup errors do not mask the real one


def test_lost_link_with_stale_getters(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    robot.stale_when_disconnected = True  # ur_rtde's getters keep returning the last packet
    robot.connected = False
    with pytest.raises(DriverError, match="lost the RTDE connection"):
        driver.read_state()
    with pytest.raises(DriverError, match="stopped accepting servo commands"):
        driver.servo_joint(np.array(HOME_Q))
    robot.connected = True  # so the fixture's cleanup can run


@pytest.mark.parametrize(
    "target",
    [
        np.array([0.0, np.nan, 0, 0, 0, 0]),
        np.array([0.0, np.inf, 0, 0, 0, 0]),
        np.zeros(5),
        np.zeros((6, 1)),
    ],
    ids=["nan", "inf", "five", "column"],
)
def test_malformed_target_is_never_sent(
    robot: FakeController, driver: RtdeUR5eDriver, target
) -> None:
    with pytest.raises(DriverError):
        driver.servo_joint(target)
    with pytest.raises(DriverError):
        driver.move_home(target)
    assert "control.servoJ" not in robot.names() and "control.moveJ" not in robot.names()


# -- homing and gripper -----------------------------------------------------------------------


def test_move_home(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    q = driver.read_state().q
    driver.servo_joint(q)
    home = q + np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0])
    mark, t0 = len(robot.calls), robot.time
    driver.move_home(home)
    after = calls_after(robot, mark)
    assert after.index("control.servoStop") < after.index("control.moveJ")  # leave servo mode
    assert robot.calls[mark + after.index("control.moveJ")][1][1:3] == (0.5, 0.5)
    np.testing.assert_allclose(driver.read_state().q, home)
    assert robot.time - t0 > 0.3 / 0.5  # slow by default
    # The move took far longer than the 20 Hz watchdog's window: it was kicked throughout.
    assert robot.program_running and "control.kickWatchdog" in after
    assert robot.calls[mark + after.index("control.moveJ")][1][3] is True  # asynchronous
    with pytest.raises(DriverError, match="refused moveJ home"):
        driver.move_home(np.full(6, 7.0))  # outside the joint limits: the controller refuses
    with pytest.raises(DriverError, match="out of range"):
        driver.move_home(home, speed=10.0)


def test_gripper(robot: FakeController, driver: RtdeUR5eDriver) -> None:
    assert "io.__init__" not in robot.names()  # opened on first use
    driver.set_gripper(True)
    assert robot.digital_out[0] and driver.read_state().gripper_closed
    driver.set_gripper(False)
    assert not robot.digital_out[0] and not driver.read_state().gripper_closed
    assert robot.names().count("io.__init__") == 1
    driver.disconnect()
    assert "io.disconnect" in robot.names()


def test_a_digital_output_gripper_counts_as_closing_for_its_rated_time(robot) -> None:
    driver = make_driver(robot, gripper_close_time=0.4)
    driver.connect()
    try:
        assert not driver.read_state().gripper_closing
        driver.set_gripper(True)
        assert driver.read_state().gripper_closing  # it reports nothing: the rated time counts
        robot.advance(0.3)
        driver.set_gripper(True)  # the same command again does not restart the clock
        assert driver.read_state().gripper_closing
        robot.advance(0.15)
        state = driver.read_state()
        assert state.gripper_closed and not state.gripper_closing
        driver.set_gripper(False)
        assert not driver.read_state().gripper_closing  # opening never holds the arm
    finally:
        driver.stop()
        driver.disconnect()
    with pytest.raises(DriverError, match="gripper_close_time"):
        make_driver(robot, gripper_close_time=float("nan"))


def test_gripper_output_choice(robot: FakeController) -> None:
    with make_driver(robot, gripper_output=3) as d:
        d.set_gripper(True)
    assert robot.digital_out[3] and not robot.digital_out[0]
    with (
        make_driver(robot, gripper_output=None) as d,
        pytest.raises(DriverError, match="no gripper"),
    ):
        d.set_gripper(True)
    with make_driver(robot, gripper_output=9) as d, pytest.raises(DriverError, match="output"):
        d.set_gripper(True)
