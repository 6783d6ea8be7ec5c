"""The control stack's press limit: it yields to a tool pressing down (the driver's tcp_force,
RTDE's actual_TCP_force), holds the press at the limit, and lets go once the policy lifts. Run
through the RtdeUR5eDriver against the ur_rtde double, whose reported wrench a test sets."""

from __future__ import annotations

import numpy as np
import pytest
from rtde_double import FakeController, rtde_driver_for

from ecd_robot.control.control import ControlConfig, ControlStack
from ecd_robot.errors import ConfigError


def drive(stack: ControlStack, goal: np.ndarray, cycles: int) -> list[float]:
    """`cycles` servo periods toward `goal`; the measured TCP height after each."""
    heights = []
    for _ in range(cycles):
        stack.set_goal(goal)
        heights.append(float(stack.cycle().tcp_position[2]))
    return heights


def press_events(stack: ControlStack) -> list:
    return [e for e in stack.events if e.rule == "press_limit"]


def test_the_stack_yields_to_a_press_holds_the_limit_and_lets_go_once_lifted():
    robot = FakeController()
    with rtde_driver_for(robot) as driver:
        stack = ControlStack(driver, cfg=ControlConfig(press_limit=40.0))
        stack.start()
        home = stack.goal.copy()
        down = home - np.array([0.0, 0.0, 0.05])
        free = drive(stack, home - np.array([0.0, 0.0, 0.01]), 300)  # free space: no yielding
        assert free[-1] == pytest.approx(home[2] - 0.01, abs=1e-3)
        assert not press_events(stack) and stack.press_floor is None

        robot.tcp_wrench[2] = 80.0  # the tool meets the table, pressing 40 N over the limit
        onset = free[-1]
        pressed = drive(stack, down, 250)  # the policy aims 4 cm lower still
        assert len(press_events(stack)) == 1  # noted once, at the onset
        assert min(pressed) > onset - 1e-3  # no lower than where the press began
        assert pressed[-1] > onset  # 40 N over the limit: the floor rises

        robot.tcp_wrench[2] = 30.0  # under the limit, still in contact: the floor sinks, slowly
        before = pressed[-1]
        sinking = drive(stack, down, 500)  # 1 s: 125 IK steps of 10 N x 1e-6 m/N, 1.25 mm
        assert before - 5e-3 < sinking[-1] < before - 3e-4  # nothing like the policy's 4 cm

        robot.tcp_wrench[2] = 0.0  # the policy lifts: the floor goes, the goal is followed
        lifted = drive(stack, home, 300)
        assert stack.press_floor is None
        assert lifted[-1] == pytest.approx(home[2], abs=1e-3)


def test_without_a_press_limit_the_stack_follows_the_goal_whatever_the_force():
    robot = FakeController()
    robot.tcp_wrench[2] = 80.0
    with rtde_driver_for(robot) as driver:
        stack = ControlStack(driver)  # the default: no press limit
        stack.start()
        goal = stack.goal - np.array([0.0, 0.0, 0.02])
        heights = drive(stack, goal, 400)
        assert heights[-1] == pytest.approx(goal[2], abs=1e-3)
        assert not press_events(stack)


def test_the_force_at_start_is_the_sensors_zero():
    """An e-Series's force sensor drifts: what it reads at start (free space) is taken as its
    bias, so a 45 N offset alone never counts as a press."""
    robot = FakeController()
    robot.tcp_wrench[2] = 45.0  # bias
    with rtde_driver_for(robot) as driver:
        stack = ControlStack(driver, cfg=ControlConfig(press_limit=40.0))
        stack.start()
        goal = stack.goal - np.array([0.0, 0.0, 0.02])
        assert drive(stack, goal, 400)[-1] == pytest.approx(goal[2], abs=1e-3)
        assert not press_events(stack)


@pytest.mark.parametrize("field, value", [("press_limit", 0.0), ("press_limit", -5.0),
                                          ("press_yield", 0.0)])  # fmt: skip
def test_a_press_limit_that_is_not_positive_is_refused(field, value):
    with pytest.raises(ConfigError, match=field):
        ControlConfig(**{field: value})
