"""ruckig joint trajectories: within their limits, clamped to joint limits, sampled by time."""

import numpy as np
import pytest
import ruckig

from ecd_robot.errors import ConfigError
from ecd_robot.robot.kinematics import HOME_Q, JOINT_UPPER
from ecd_robot.robot.trajectory import JointTrajectory, TrajectoryLimits

LIMITS = TrajectoryLimits(max_velocity=1.0, max_acceleration=3.0, max_jerk=30.0)


def sampled(trajectory, t0, n, dt=0.002):
    """n samples from t0 every dt: positions, velocities, accelerations."""
    samples = [trajectory.sample(t0 + i * dt) for i in range(n)]
    return tuple(
        np.array([getattr(s, f) for s in samples]) for f in ("position", "velocity", "acceleration")
    )


def test_streamed_targets_stay_within_velocity_acceleration_and_jerk_limits():
    trajectory = JointTrajectory(HOME_Q, 0.0, LIMITS)
    rng = np.random.default_rng(0)
    parts = []
    for k in range(40):  # a new target every 8 ms (the IK rate), 0.32 s of streaming
        trajectory.set_target(HOME_Q + rng.uniform(-0.5, 0.5, 6), k * 0.008)
        parts.append(sampled(trajectory, k * 0.008, 4))
    p, v, a = (np.concatenate([part[i] for part in parts]) for i in range(3))
    assert np.abs(v).max() <= LIMITS.max_velocity + 1e-9
    assert np.abs(a).max() <= LIMITS.max_acceleration + 1e-9
    # Re-planning keeps acceleration continuous: its change per cycle stays within the jerk.
    assert np.abs(np.diff(a, axis=0)).max() / 0.002 <= LIMITS.max_jerk * (1 + 1e-6)
    assert np.abs(np.diff(p, axis=0)).max() <= LIMITS.max_velocity * 0.002 + 1e-9  # no jumps


def test_targets_beyond_the_joint_limits_are_clamped_before_ruckig():
    trajectory = JointTrajectory(HOME_Q, 0.0, LIMITS)
    assert trajectory.set_target(np.full(6, 100.0), 0.0)
    np.testing.assert_allclose(trajectory.target, JOINT_UPPER - LIMITS.joint_limit_margin)
    end = trajectory.sample(trajectory.end_time + 1.0)
    assert end.finished and (end.position <= JOINT_UPPER - LIMITS.joint_limit_margin + 1e-9).all()


def test_replanning_late_continues_the_same_curve():
    # A target re-sent at an arbitrary (late) time re-plans from the state the curve has at
    # that time: position, velocity and acceleration carry over, and the motion is unchanged.
    a = JointTrajectory(HOME_Q, 0.0, LIMITS)
    b = JointTrajectory(HOME_Q, 0.0, LIMITS)
    target = HOME_Q + 0.4
    a.set_target(target, 0.0)
    b.set_target(target, 0.0)
    b.set_target(target, 0.1037)  # the IK cycle ran late
    for t in (0.1037, 0.2, 0.35, a.end_time):
        sa, sb = a.sample(t), b.sample(t)
        np.testing.assert_allclose(sb.position, sa.position, atol=1e-6)
        np.testing.assert_allclose(sb.velocity, sa.velocity, atol=1e-5)


def test_bad_inputs():
    with pytest.raises(ConfigError):
        TrajectoryLimits(max_velocity=-1)
    trajectory = JointTrajectory(HOME_Q, 0.0, LIMITS)
    with pytest.raises(ConfigError, match="6 finite"):
        trajectory.set_target(np.full(6, np.nan), 0.0)


def test_a_failed_replan_falls_back_then_keeps_the_old_trajectory(monkeypatch):
    trajectory = JointTrajectory(HOME_Q, 0.0, LIMITS)
    trajectory.set_target(HOME_Q + 0.3, 0.0)
    calls = []
    real = trajectory._ruckig.calculate

    def flaky(inp, out):
        calls.append(inp.synchronization)
        if inp.synchronization == ruckig.Synchronization.Time:
            raise ruckig.RuckigError("[ruckig] error in step 2 in dof: 2 for t sync")
        return real(inp, out)

    monkeypatch.setattr(trajectory, "_ruckig", type("R", (), {"calculate": staticmethod(flaky)}))
    trajectory.set_target(HOME_Q + 0.5, 0.1)  # time sync fails: per-joint profiles instead
    assert calls == [ruckig.Synchronization.Time, ruckig.Synchronization.No]
    np.testing.assert_allclose(trajectory.target, HOME_Q + 0.5)
    assert trajectory.failed_plans == 0

    def broken(inp, out):
        raise ruckig.RuckigError("always")

    monkeypatch.setattr(trajectory, "_ruckig", type("R", (), {"calculate": staticmethod(broken)}))
    now_plan = trajectory.sample(0.2).position
    trajectory.set_target(HOME_Q - 0.5, 0.2)  # nothing computes: the previous plan stands
    assert trajectory.failed_plans == 1
    np.testing.assert_allclose(trajectory.sample(0.2).position, now_plan)
    np.testing.assert_allclose(trajectory.sample(trajectory.end_time).position, HOME_Q + 0.5)
