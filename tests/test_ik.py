"""mink IK on the TCP: reaches targets in the workspace, keeps limits and table clearance."""

import numpy as np
import pytest

from ecd_robot.control.ik import IkConfig, TcpIk
from ecd_robot.errors import ConfigError
from ecd_robot.robot.kinematics import (
    HOME_Q,
    JOINT_LOWER,
    JOINT_UPPER,
    R_TOOL_DOWN,
    MujocoKinematics,
    rotation_angle_deg,
    tool_down,
)
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW


@pytest.fixture(scope="module")
def ik():
    return TcpIk()


def test_ik_reaches_100_random_workspace_targets_within_1mm(ik):
    fk = MujocoKinematics()
    rng = np.random.default_rng(0)
    for p in rng.uniform(WORKSPACE_LOW, WORKSPACE_HIGH, size=(100, 3)):
        ik.reset(HOME_Q)
        result = ik.solve(p, tolerance=1e-4, max_steps=1500)
        _, tcp = fk.forward(result.q_cmd)  # checked on an independent FK, not the solver's own
        assert np.linalg.norm(tcp[:3, 3] - p) < 1e-3, p
        assert rotation_angle_deg(tcp[:3, :3], R_TOOL_DOWN) < 1.0
        assert (result.q_cmd >= JOINT_LOWER).all() and (result.q_cmd <= JOINT_UPPER).all()


def test_each_ik_step_respects_the_joint_velocity_limit(ik):
    ik.reset(HOME_Q)
    far = np.array([0.1, 0.35, 0.05])
    q = HOME_Q.copy()
    for _ in range(50):
        step = ik.step(far)
        assert np.abs(step.q_cmd - q).max() <= ik.cfg.max_joint_velocity * ik.cfg.dt + 1e-9
        q = step.q_cmd


def test_ik_keeps_the_gripper_clear_of_the_table(ik):
    ik.reset(HOME_Q)
    below_table = np.array([-0.13, 0.49, -0.10])
    clearances = []
    for _ in range(1250):  # 10 s of pulling toward a target 10 cm below the table top
        result = ik.step(below_table)
        clearances.append(ik.table_clearance())
    assert min(clearances) > ik.cfg.table_clearance - 1e-3
    assert result.position_error > 0.05  # it stays at the boundary, short of the target


def test_ik_resyncs_only_when_the_measured_state_drifts(ik):
    ik.reset(HOME_Q)
    near = HOME_Q + 0.01
    assert not ik.step(np.array([-0.13, 0.49, 0.3]), q_meas=near).resynced
    far = HOME_Q + 0.3
    assert ik.step(np.array([-0.13, 0.49, 0.3]), q_meas=far).resynced


@pytest.mark.parametrize("bad", [[np.nan, 0.5, 0.3], [0.1, 0.2], "x"])
def test_bad_ik_targets_are_rejected(ik, bad):
    with pytest.raises((ConfigError, ValueError)):
        ik.step(np.asarray(bad, dtype=object).astype(float) if bad != "x" else bad)


def test_ik_config_validation():
    with pytest.raises(ConfigError, match="rate_hz"):
        IkConfig(rate_hz=0)


def test_the_tool_can_be_turned_about_its_axis():
    ik = TcpIk(IkConfig(tool_yaw=np.pi / 2))
    ik.reset(HOME_Q)
    target = np.array([-0.15, 0.45, 0.2])
    result = ik.solve(target, tolerance=1e-4, max_steps=1500)
    _, tcp = MujocoKinematics().forward(result.q_cmd)
    assert np.linalg.norm(tcp[:3, 3] - target) < 1e-3
    assert rotation_angle_deg(tcp[:3, :3], tool_down(np.pi / 2)) < 1.0


def _mink_reference(ik: TcpIk, p_target: np.ndarray):
    """mink's own QP and step for the same tasks and limits (what ik_qp must reproduce)."""
    import mink

    from ecd_robot.control.ik import DAMPING

    ik.tcp_task.set_target(mink.SE3.from_rotation_and_translation(ik._orientation, p_target))
    tasks = [ik.tcp_task, ik.posture_task]
    problem = mink.build_ik(ik.configuration, tasks, ik.cfg.dt, DAMPING, ik.limits)
    velocity = mink.solve_ik(
        ik.configuration, tasks, ik.cfg.dt, "daqp", damping=DAMPING, limits=ik.limits
    )
    return problem, velocity * ik.cfg.dt


def _walk_to_the_table(ik: TcpIk):
    """Configurations along a pull toward a target below the table (collision rows active),
    from home and from random joint offsets (joint bounds near their limits and the step cap)."""
    rng = np.random.default_rng(3)
    below_table = np.array([-0.13, 0.49, -0.10])
    starts = [HOME_Q] + [HOME_Q + rng.uniform(-0.6, 0.6, 6) for _ in range(4)]
    for start in starts:
        ik.reset(start)
        for _ in range(300):
            target = (
                below_table if rng.random() < 0.7 else rng.uniform(WORKSPACE_LOW, WORKSPACE_HIGH)
            )
            yield target
            ik.step(target)


def test_the_fused_qp_is_minks_qp(ik):
    """ik_qp builds the objective and the feasible set of mink.build_ik, and its step is
    mink.solve_ik's, over configurations with and without active table rows and bounds."""
    import mink

    active_rows = tight_bounds = 0
    for target in _walk_to_the_table(ik):
        problem, reference_step = _mink_reference(ik, target)
        qp = ik.qp.build(ik.configuration.data, ik.tcp_task.transform_target_to_world, ik.cfg.dt)
        np.testing.assert_allclose(qp.H, problem.P, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(qp.c, problem.q, rtol=1e-9, atol=1e-12)
        # Same feasible set: the simple bounds are the tighter of mink's two pairs of rows,
        # the general rows mink's finite collision rows.
        finite = np.isfinite(problem.h)
        G, h = problem.G[finite], problem.h[finite]
        joint_rows = np.abs(G[:, None, :] - np.vstack([np.eye(6), -np.eye(6)])[None]).max(axis=2)
        on_joint = (joint_rows < 1e-15).any(axis=1)
        upper = np.min([h[on_joint & (np.abs(G[:, j] - 1) < 1e-15)] for j in range(6)], axis=1)
        lower = -np.min([h[on_joint & (np.abs(G[:, j] + 1) < 1e-15)] for j in range(6)], axis=1)
        np.testing.assert_allclose(qp.upper, upper, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(qp.lower, lower, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(qp.G, G[~on_joint], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(qp.h, h[~on_joint], rtol=1e-9, atol=1e-12)
        step = ik.qp.solve(qp)
        np.testing.assert_allclose(step, reference_step, rtol=1e-7, atol=1e-10)
        active_rows += qp.G.shape[0] > 0
        step_cap = ik.cfg.max_joint_velocity * ik.cfg.dt
        tight_bounds += bool((np.abs(step) > step_cap - 1e-9).any())
    assert active_rows > 100 and tight_bounds > 50  # both kinds of constraint were exercised
    assert isinstance(ik.tcp_task, mink.FrameTask)


def test_an_infeasible_ik_qp_is_a_clear_error():
    """A configuration past the joint-limit margin makes the bounds cross: no solution, said."""
    from ecd_robot.control.ik import IkError

    ik = TcpIk()
    q = HOME_Q.copy()
    q[1] = JOINT_UPPER[1] - 0.01  # inside the 0.11 rad margin: the lower bound exceeds the upper
    ik.reset(q)
    with pytest.raises(IkError, match="no solution"):
        ik.step(ik.tcp_position())


@pytest.mark.parametrize("angle", [0.0, 1e-7, 1e-4, 0.3, 2.5])
def test_the_fused_se3_log_and_jacobian_are_minks(angle):
    """ik_qp's SE(3) log and inverse left jacobian are mink's, on both sides of its small-angle
    thresholds (the IK's orientation error is usually tiny)."""
    import mink

    from ecd_robot.control.ik_qp import se3_ljacinv, se3_log

    rng = np.random.default_rng(int(angle * 1e7) % 1000)
    for _ in range(20):
        axis = rng.normal(size=3)
        twist = np.concatenate([rng.normal(size=3) * 0.2, angle * axis / np.linalg.norm(axis)])
        pose = mink.SE3.exp(twist)
        np.testing.assert_allclose(se3_log(pose.wxyz_xyz), pose.log(), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(
            se3_ljacinv(twist), mink.SE3.ljacinv(twist), rtol=1e-9, atol=1e-12
        )
