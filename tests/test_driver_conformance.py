"""One contract, every driver: the simulated UR5e, the ur_rtde driver against its double, and
the ur_rtde driver through the real ur_rtde library against the UR controller emulator (its
sockets, its 500 Hz loop) must behave the same way wherever the `RobotDriver` protocol promises
something."""

from __future__ import annotations

import contextlib
import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from conftest import PATIENT_SAFETY, PATIENT_WATCHDOG_HZ
from rtde_double import FakeController, rtde_driver_for

from ecd_robot.control.control import ControlStack, SafetyStop
from ecd_robot.control.safety import SafetyConfig, SafetyLayer, tcp_position
from ecd_robot.drivers.base import DriverError, ProtectiveStopError, RobotDriver
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.emulator.process import EmulatorProcess
from ecd_robot.errors import EcdError
from ecd_robot.robot.kinematics import HOME_Q, dh_forward, tcp_from_tool0


@dataclass
class Rig:
    driver: RobotDriver
    trigger_protective_stop: Callable[[], None]
    freeze_state: Callable[[], None]  # the link stays up, the state stops changing
    close: Callable[[], None] = lambda: None
    safety: SafetyConfig = field(default_factory=SafetyConfig)  # the control stack's
    # The driver paces servo_joint by the host's clock: a period is the least a call takes (a
    # loaded machine makes it longer), not an exact figure as on a simulated clock.
    realtime: bool = False


def sim_rig() -> Rig:
    driver = MujocoUR5eDriver()

    def freeze() -> None:
        driver.faults.freeze_state = (driver.cycle, 10**9)

    return Rig(driver, lambda: driver._trip("injected by the test"), freeze)


def rtde_rig() -> Rig:
    robot = FakeController()
    driver = rtde_driver_for(robot)
    return Rig(
        driver, robot.trigger_protective_stop, lambda: setattr(robot, "frozen_packets", True)
    )


def emulator_rig() -> Rig:
    """The unmodified driver, the real ur_rtde, and the emulator in its own process."""
    emulator = EmulatorProcess().start()
    # Real time in the test process: watchdogs a pause of the loaded host cannot trip (the
    # watchdogs' own tests are in test_emulator_faults.py).
    driver = RtdeUR5eDriver(emulator.host, watchdog_hz=PATIENT_WATCHDOG_HZ)

    def protective_stop() -> None:
        # A stop on the controller reaches the driver with the next state package (2 ms).
        emulator.command("protective_stop")
        deadline = time.monotonic() + 2.0
        while not driver.read_state().protective_stop and time.monotonic() < deadline:
            time.sleep(0.005)

    def close() -> None:
        # The driver lets go first: ur_rtde's threads abort the whole process (std::terminate
        # on a broken pipe) when the controller vanishes under a live control interface.
        with contextlib.suppress(DriverError):
            driver.disconnect()
        gc.collect()  # ur_rtde's interfaces held by a traceback's cycles: free them now
        emulator.close()

    return Rig(
        driver,
        protective_stop,
        lambda: emulator.command("stall receive on"),
        close,
        realtime=True,
        safety=PATIENT_SAFETY,
    )


@pytest.fixture(params=[sim_rig, rtde_rig, emulator_rig], ids=["mujoco", "rtde", "emulator"])
def rig(request):
    made = request.param()
    yield made
    made.close()


def test_implements_the_protocol(rig):
    assert isinstance(rig.driver, RobotDriver)


def test_state_after_connect_is_consistent(rig):
    with rig.driver as driver:
        state = driver.read_state()
        assert state.q.shape == (6,) and state.qd.shape == (6,)
        np.testing.assert_allclose(state.q, HOME_Q, atol=1e-6)
        expected = tcp_from_tool0(dh_forward(state.q))
        np.testing.assert_allclose(state.tcp_position, expected[:3, 3], atol=1e-4)
        assert not state.stopped
        # The tool's force (actual_TCP_force over RTDE): read, and nothing at home in free space.
        assert state.tcp_force is not None and state.tcp_force.shape == (3,)
        assert np.linalg.norm(state.tcp_force) < 1.0


def test_streaming_advances_the_clock_and_the_arm_follows(rig):
    with rig.driver as driver:
        t0 = driver.now()
        target = HOME_Q.copy()
        for k in range(1, 500):  # 1 s of a slow ramp on the base joint (0.1 rad/s)
            target[0] = HOME_Q[0] + 0.0002 * k
            driver.servo_joint(target)
        elapsed, expected = driver.now() - t0, 499 * driver.settings.period
        if rig.realtime:
            assert elapsed >= 0.95 * expected
        else:
            assert elapsed == pytest.approx(expected, rel=0.05)
        for _ in range(500):
            driver.idle()
        assert abs(driver.read_state().q[0] - target[0]) < 1e-3


@pytest.mark.parametrize("bad", [np.full(6, np.nan), np.zeros(5)], ids=["nan", "shape"])
def test_malformed_targets_are_refused(rig, bad):
    with rig.driver as driver:
        with pytest.raises(DriverError):
            driver.servo_joint(bad)
        np.testing.assert_allclose(driver.read_state().q, HOME_Q, atol=1e-6)


def test_a_protective_stop_refuses_commands_and_stays(rig):
    with rig.driver as driver:
        driver.servo_joint(HOME_Q)
        rig.trigger_protective_stop()
        assert driver.read_state().protective_stop
        with pytest.raises(ProtectiveStopError):
            driver.servo_joint(HOME_Q)
        assert driver.read_state().protective_stop  # never reset by the driver


def test_leaving_the_context_on_an_error_stops_the_arm(rig):
    with pytest.raises(RuntimeError, match="boom"), rig.driver as driver:
        driver.servo_joint(HOME_Q)
        raise RuntimeError("boom")
    with pytest.raises(DriverError):
        driver.servo_joint(HOME_Q)  # disconnected: refused, not silently accepted


def test_a_protective_stop_survives_a_reconnect(rig):
    driver = rig.driver
    driver.connect()
    rig.trigger_protective_stop()
    driver.disconnect()
    with pytest.raises(ProtectiveStopError):
        driver.connect()


def stack_on(rig: Rig) -> ControlStack:
    rig.driver.connect()
    stack = ControlStack(rig.driver, SafetyLayer(rig.safety))
    stack.start()
    return stack


def stream_goal(stack: ControlStack, offset: list[float], cycles: int) -> None:
    """Send a TCP goal offset from home every cycle for `cycles` servo periods."""
    goal = tcp_position(HOME_Q) + np.array(offset)
    for _ in range(cycles):
        stack.set_goal(goal)
        stack.cycle()


def test_the_stack_moves_the_tcp(rig):
    stack = stack_on(rig)
    goal = tcp_position(HOME_Q) + np.array([0.03, -0.02, -0.04])
    # On the host's clock, late cycles make each servoJ step longer, and the safety layer
    # clips them to the joint limits per period: a loaded machine arrives later (measured: half
    # the cycles late beside two trainings, 5 cm in ~3 s instead of ~1 s).
    state = stack.move_to(goal, tolerance=2e-3, timeout=20.0 if rig.realtime else 5.0)
    assert np.linalg.norm(state.tcp_position - goal) < 2e-3
    rig.driver.disconnect()


def test_the_stack_stops_on_a_frozen_state_stream(rig):
    stack = stack_on(rig)
    stream_goal(stack, [0.03, 0.0, 0.0], 20)
    rig.freeze_state()
    with pytest.raises(SafetyStop, match="stale_state"):
        for _ in range(200):
            stack.cycle()


def test_the_stack_stops_on_a_protective_stop_mid_motion(rig):
    stack = stack_on(rig)
    stream_goal(stack, [0.05, 0.0, 0.0], 50)
    rig.trigger_protective_stop()
    with pytest.raises((SafetyStop, ProtectiveStopError)):
        stream_goal(stack, [0.05, 0.0, 0.0], 10)
    assert stack.safety.stopped or rig.driver.read_state().protective_stop
    with pytest.raises((SafetyStop, ProtectiveStopError)):
        stack.cycle()  # and it stays stopped


def test_the_stack_refuses_a_controller_tcp_that_differs_from_the_model():
    robot = FakeController()
    robot.tcp_offset = 0.0  # the pendant still has the flange as its TCP
    with (
        rtde_driver_for(robot) as driver,
        pytest.raises(EcdError, match="set the controller's TCP"),
    ):
        ControlStack(driver).start()


def test_the_stack_refuses_to_start_inside_a_joint_limit_margin():
    q = HOME_Q.copy()
    q[5] = 2 * np.pi - 0.02  # wrist 3 almost at its limit
    with rtde_driver_for(FakeController(q=q)) as driver, pytest.raises(EcdError, match="limits"):
        ControlStack(driver).start()
