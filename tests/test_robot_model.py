"""The UR5e model: generated files up to date, FK cross-check, home pose, servo behaviour."""

import mujoco
import numpy as np
import pytest

from ecd_robot.robot import ur5e_description as desc
from ecd_robot.robot.kinematics import (
    HOME_Q,
    R_TOOL_DOWN,
    ModelError,
    MujocoKinematics,
    cross_check,
    dh_forward,
    dh_tcp_position,
    load_mujoco_model,
    rotation_angle_deg,
    tcp_from_tool0,
)


@pytest.mark.parametrize("path", list(desc.GENERATED), ids=lambda p: p.name)
def test_committed_model_files_match_the_generator(path):
    assert path.read_text() == desc.GENERATED[path](), (
        f"{path.name} is stale: run `python -m ecd_robot.robot.ur5e_description`"
    )


def test_fk_of_mjcf_urdf_and_dh_agree_over_1000_configurations():
    check = cross_check(samples=1000, seed=0)
    assert check.samples == 1000
    assert check.within(position_mm=0.1, rotation_deg=0.01), check


def test_dh_forward_matches_a_hand_computed_pose():
    # All joints at zero: the arm lies along -x; tool0 = (a2 + a3, -(d4 + d6), d1 - d5),
    # tool z along -y.
    t = dh_forward(np.zeros(6))
    np.testing.assert_allclose(t[:3, 3], [-0.8172, -0.2329, 0.0628], atol=1e-9)
    np.testing.assert_allclose(t[:3, 2], [0, -1, 0], atol=1e-9)


def test_the_safety_layers_scalar_tcp_position_is_the_dh_chains():
    rng = np.random.default_rng(0)
    for q in rng.uniform(-2 * np.pi, 2 * np.pi, (1000, 6)):
        np.testing.assert_allclose(
            dh_tcp_position(q), tcp_from_tool0(dh_forward(q))[:3, 3], atol=1e-12
        )


def test_home_keyframe_points_the_tool_down_inside_the_reach():
    _, tcp = MujocoKinematics().forward(HOME_Q)
    assert rotation_angle_deg(tcp[:3, :3], R_TOOL_DOWN) < 1e-6
    assert 0.3 < np.linalg.norm(tcp[:2, 3]) < 0.6 and 0.2 < tcp[2, 3] < 0.5


def test_servos_hold_home_against_gravity_without_contacts():
    model = load_mujoco_model()
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    for _ in range(1000):  # 2 s
        mujoco.mj_step(model, data)
    assert np.abs(data.qpos[:6] - HOME_Q).max() < 1e-4
    assert data.ncon == 0  # the arm neither touches the table nor itself at home


def test_model_has_the_published_limits_and_the_tcp_offset():
    model = load_mujoco_model()
    ranges = np.array([model.joint(n).range for n in desc.JOINT_NAMES])
    np.testing.assert_allclose(ranges[:, 1], [2 * np.pi] * 2 + [np.pi] + [2 * np.pi] * 3)
    forces = np.array([model.actuator(n).forcerange[1] for n in desc.ACTUATOR_NAMES])
    np.testing.assert_allclose(forces, [150, 150, 150, 28, 28, 28])
    tool0, tcp = MujocoKinematics(model).forward(HOME_Q)
    assert np.linalg.norm(tcp[:3, 3] - tool0[:3, 3]) == pytest.approx(desc.TCP_OFFSET)


def test_missing_model_file_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="regenerate"):
        load_mujoco_model(tmp_path / "nope.xml")
