"""Each safety rule triggers its action, with an event naming the reason; stops latch."""

import numpy as np
import pytest

from ecd_robot.control.safety import SafetyConfig, SafetyLayer, tcp_position
from ecd_robot.drivers.base import RobotState
from ecd_robot.errors import ConfigError
from ecd_robot.robot.kinematics import HOME_Q, dh_forward, tcp_from_tool0

HOME_TCP = tcp_position(HOME_Q)


def state_at(q, t, **flags):
    return RobotState(timestamp=t, q=np.asarray(q, float), qd=np.zeros(6),
                      tcp_pose=tcp_from_tool0(dh_forward(q)), **flags)  # fmt: skip


def rules(layer, action=None):
    return [e.rule for e in layer.events if action is None or e.action == action]


@pytest.fixture
def layer():
    safety = SafetyLayer()
    safety.resume(HOME_Q, 0.0)
    return safety


def test_nan_target_stops(layer):
    assert layer.guard_target(np.array([np.nan, 0.5, 0.3]), HOME_TCP, 0.0) is None
    assert layer.stopped and rules(layer, "stop") == ["invalid_target"]


def test_targets_are_clipped_to_the_workspace_and_step_capped(layer):
    outside = np.array([HOME_TCP[0], HOME_TCP[1], 5.0])
    p = layer.guard_target(outside, HOME_TCP, 0.0)
    assert "workspace" in rules(layer, "clip") and "target_step" in rules(layer, "clip")
    assert np.linalg.norm(p - HOME_TCP) == pytest.approx(layer.cfg.max_target_step)
    far_inside = layer.cfg.workspace_low
    p = layer.guard_target(np.array(far_inside), HOME_TCP, 0.1)
    assert np.linalg.norm(p - HOME_TCP) == pytest.approx(layer.cfg.max_target_step)
    assert not layer.stopped


def test_stale_targets_hold_then_stop(layer):
    layer.guard_target(HOME_TCP, HOME_TCP, 0.0)
    assert layer.input_status(0.2) == "ok"
    assert layer.input_status(0.5) == "hold" and rules(layer, "hold") == ["stale_target"]
    assert not layer.stopped
    assert layer.input_status(1.2) == "stop" and layer.stopped


def test_joint_limit_margin_clips_the_command():
    layer = SafetyLayer()
    start = HOME_Q.copy()
    start[2] = np.pi - 0.05  # elbow already inside the margin
    layer.resume(start, 0.0)
    q = start.copy()
    q[2] = np.pi  # toward its hard limit
    safe = layer.guard_command(q, 0.002)
    assert "joint_limit" in rules(layer, "clip")
    assert safe[2] < start[2]  # pulled back toward the margin, never further out


def test_a_layer_that_was_never_given_a_start_refuses_to_command():
    layer = SafetyLayer()
    assert layer.guard_command(HOME_Q, 0.0) is None
    assert layer.stopped and rules(layer, "stop") == ["no_reference"]


def test_joint_velocity_and_acceleration_are_capped(layer):
    jump = HOME_Q + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.05])  # 25 rad/s on wrist 3
    safe = layer.guard_command(jump, 0.002)
    assert {"joint_velocity", "joint_acceleration"} <= set(rules(layer, "clip"))
    assert np.abs(safe - HOME_Q).max() / 0.002 <= layer.cfg.max_joint_acceleration * 0.002 + 1e-9


def test_tcp_speed_is_capped():
    layer = SafetyLayer(SafetyConfig(max_joint_velocity=10.0, max_joint_acceleration=1e4))
    layer.resume(HOME_Q, 0.0)
    q = HOME_Q + np.array([0.015, 0.0, 0.0, 0.0, 0.0, 0.0])  # base joint at 0.5 m: 3.7 m/s
    safe = layer.guard_command(q, 0.002)
    assert rules(layer, "clip") == ["tcp_speed"]
    speed = np.linalg.norm(tcp_position(safe) - HOME_TCP) / 0.002
    assert speed == pytest.approx(layer.cfg.max_tcp_speed, rel=0.02)


def test_nan_command_stops_and_the_stop_latches_until_acknowledged(layer):
    assert layer.guard_command(np.full(6, np.nan), 0.002) is None
    assert layer.stopped
    for t in (0.004, 10.0):  # nothing resets it by itself
        assert layer.guard_command(HOME_Q, t) is None
    layer.acknowledge(10.0, "operator", HOME_Q)
    assert not layer.stopped and rules(layer)[-1] == "acknowledge"
    # The first command after the acknowledgement is rate-limited like any other.
    safe = layer.guard_command(HOME_Q + 0.5, 10.002)
    assert np.abs(safe - HOME_Q).max() <= layer.cfg.max_joint_velocity * 0.002 + 1e-9


@pytest.mark.parametrize(
    ("flags", "detail"),
    [({"protective_stop": True}, "protective"), ({"emergency_stop": True}, "emergency"),
     ({"program_running": False}, "stopped executing")],
)  # fmt: skip
def test_controller_stops_stop(layer, flags, detail):
    layer.check_state(state_at(HOME_Q, 0.0, **flags), HOME_Q, 0.0)
    assert layer.stopped and detail in layer.stop_reason


def test_a_controller_fault_stops(layer):
    layer.check_state(state_at(HOME_Q, 0.0, fault="safety mode SAFEGUARD_STOP (5)"), HOME_Q, 0.0)
    assert layer.stopped and "SAFEGUARD_STOP" in layer.stop_reason


def test_targets_sent_faster_than_the_policy_rate_gain_nothing(layer):
    p = HOME_TCP.copy()
    far = HOME_TCP + np.array([0.1, 0.0, 0.0])
    for k in range(10):  # ten goals in 20 ms
        p = layer.guard_target(far, p, 0.002 * k)
    assert np.linalg.norm(p - HOME_TCP) <= layer.cfg.max_target_step + 9 * 0.25 * 0.002 + 1e-9


def test_a_late_cycle_moves_at_most_one_and_a_half_periods(layer):
    late = layer.guard_command(HOME_Q + 0.2, 0.05)  # 25 periods after the last command
    limit = layer.cfg.max_joint_velocity * 1.5 * layer.cfg.servo_period
    assert np.abs(late - HOME_Q).max() <= limit + 1e-9


def test_frozen_state_stream_stops(layer):
    frozen = state_at(HOME_Q, 1.0)
    layer.check_state(frozen, HOME_Q, 1.0)
    layer.check_state(frozen, HOME_Q, 1.05)
    assert not layer.stopped
    layer.check_state(frozen, HOME_Q, 1.2)
    assert layer.stopped and rules(layer, "stop") == ["stale_state"]


def test_measured_tcp_outside_the_workspace_stops(layer):
    q = HOME_Q.copy()
    q[0] += 1.0  # swings the TCP far out of the box
    layer.check_state(state_at(q, 0.0), q, 0.0)
    assert layer.stopped and rules(layer, "stop") == ["workspace"]


def test_tracking_error_stops_only_when_it_persists(layer):
    lagging = HOME_Q.copy()
    lagging[1] += 0.2
    layer.check_state(state_at(HOME_Q, 0.0), lagging, 0.0)
    layer.check_state(state_at(HOME_Q, 0.1), lagging, 0.1)
    assert not layer.stopped
    layer.check_state(state_at(HOME_Q, 0.15), HOME_Q, 0.15)  # recovers: the timer resets
    layer.check_state(state_at(HOME_Q, 0.3), lagging, 0.3)
    layer.check_state(state_at(HOME_Q, 0.45), lagging, 0.45)
    assert not layer.stopped
    layer.check_state(state_at(HOME_Q, 0.55), lagging, 0.55)
    assert layer.stopped and rules(layer, "stop") == ["tracking_error"]


def test_watchdog_stops_a_silent_loop(layer):
    layer.tick(0.0)
    layer.tick(0.002)
    assert not layer.stopped
    layer.tick(0.2)
    assert layer.stopped and rules(layer, "stop") == ["watchdog"]


def test_events_reach_the_callback():
    seen = []
    layer = SafetyLayer(on_event=seen.append)
    layer.guard_target(np.array([0.0, 0.0, 9.0]), HOME_TCP, 0.0)
    assert seen and seen[0].rule == "workspace" and "clipped" in seen[0].detail


@pytest.mark.parametrize(
    "kwargs", [{"workspace_low": (0.2, 0.3, 0.02)}, {"max_tcp_speed": -1.0},
               {"stale_target_hold": 2.0}],
)  # fmt: skip
def test_bad_safety_config_is_rejected(kwargs):
    with pytest.raises(ConfigError):
        SafetyConfig(**kwargs)


def test_a_lookahead_the_tracking_monitor_cannot_follow_is_said_before_any_motion():
    import warnings

    from ecd_robot.control.control import ControlConfig, ControlStack, lookahead_lag_warning
    from ecd_robot.drivers.base import ServoSettings
    from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver

    cfg, limits = ControlConfig(), SafetyConfig()
    assert lookahead_lag_warning(0.05, cfg, limits) is None  # the nominal setting
    assert lookahead_lag_warning(0.1, cfg, limits) is None  # kept its episodes in the grid
    message = lookahead_lag_warning(0.2, cfg, limits)  # stopped all 40 of them
    assert message is not None and "0.16 rad and 40 mm" in message and "0.1 s or less" in message
    driver = MujocoUR5eDriver(ServoSettings(lookahead_time=0.2))
    with pytest.warns(RuntimeWarning, match="servoJ lookahead 0.2 s"):
        ControlStack(driver)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ControlStack(MujocoUR5eDriver())  # nominal: silent
