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
