"""One contract, every driver: the simulated UR5e and the ur_rtde driver (against its double)
must behave the same way wherever the `RobotDriver` protocol promises something."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest
from rtde_double import FakeController

from ecd_robot.drivers.base import DriverError, ProtectiveStopError, RobotDriver
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.robot.kinematics import HOME_Q, dh_forward, tcp_from_tool0


@dataclass
class Rig:
    driver: RobotDriver
    trigger_protective_stop: Callable[[], None]


def sim_rig() -> Rig:
    driver = MujocoUR5eDriver()
    return Rig(driver, lambda: driver._trip("injected by the test"))


def rtde_rig() -> Rig:
    robot = FakeController()
    driver = RtdeUR5eDriver(
        robot.host,
        control_factory=robot.control_factory,
        receive_factory=robot.receive_factory,
        io_factory=robot.io_factory,
        clock=robot.clock,
    )
    return Rig(driver, robot.trigger_protective_stop)


@pytest.fixture(params=[sim_rig, rtde_rig], ids=["mujoco", "rtde"])
def rig(request):
    return request.param()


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


def test_streaming_advances_the_clock_and_the_arm_follows(rig):
    with rig.driver as driver:
        t0 = driver.now()
        target = HOME_Q.copy()
        for k in range(1, 500):  # 1 s of a slow ramp on the base joint (0.1 rad/s)
            target[0] = HOME_Q[0] + 0.0002 * k
            driver.servo_joint(target)
        assert driver.now() - t0 == pytest.approx(499 * driver.settings.period, rel=0.05)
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
