"""Domain randomisation of the simulated UR5e (issue 20): every perturbation is named, checked,
seeded and does what it says, in the UR5e environments and in `ecd eval --robot ur5e-sim`."""

from __future__ import annotations

import json
import math

import mujoco
import numpy as np
import pytest

from ecd_robot.deploy.randomize import EpisodePerturbation, NominalModel
from ecd_robot.deploy.ur5e_env import UR5eTaskEnv
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.perception.camera import CameraModel
from ecd_robot.sim.scenes import build_scene, place
from ecd_robot.world.perturbations import PERTURBATIONS, parse_randomization
from ecd_robot.world.tasks import TaskState, sample_task_state, task_scene


def test_specs_parse_and_every_bad_one_is_refused_with_the_reason():
    assert parse_randomization("camera_position=5, dropout=0.1") == {
        "camera_position": 5.0, "dropout": 0.1,
    }  # fmt: skip
    assert parse_randomization("") == {} and parse_randomization(None) == {}
    bad = {
        "shake=1": "valid randomisations: camera_position",
        "dropout": "needs a magnitude",
        "dropout=lots": "not a number",
        "dropout=nan": r"\[0, 1\] probability",
        "camera_position=-1": r"\[0, 500\] mm",
        "servo_lag=0.01": r"\[0.03, 0.2\] s",
        "dropout=0.1,dropout=0.2": "given twice",
    }
    for text, message in bad.items():
        with pytest.raises(ConfigError, match=message):
            parse_randomization(text)
    with pytest.raises(UnknownNameError):
        parse_randomization("shake=1")
    assert all(p.what and p.unit for p in PERTURBATIONS.values())


def test_a_draw_is_seeded_and_has_exactly_the_stated_magnitude():
    spec = {"camera_position": 8.0, "camera_rotation": 2.0, "camera_focal": 0.05}
    a, b = EpisodePerturbation.draw(spec, 3), EpisodePerturbation.draw(spec, 3)
    assert np.array_equal(a.camera_offset, b.camera_offset)
    assert not np.array_equal(a.camera_offset, EpisodePerturbation.draw(spec, 4).camera_offset)
    true = CameraModel(np.diag([500.0, 500.0, 1.0]), np.zeros(5), 640, 480, np.eye(4))
    off = a.calibration(true)
    assert np.linalg.norm(off.T_base_cam[:3, 3]) == pytest.approx(0.008)
    angle = math.degrees(math.acos((np.trace(off.T_base_cam[:3, :3]) - 1) / 2))
    assert angle == pytest.approx(2.0, abs=1e-6)
    assert off.K[0, 0] in (pytest.approx(525.0), pytest.approx(475.0))
    assert true.T_base_cam[0, 3] == 0.0  # the true model is left alone


def test_model_perturbations_start_from_the_nominal_model_every_episode():
    model = build_scene("push-v3")
    nominal = NominalModel.of(model, task_scene("push-v3"))
    puck = model.body("obj").id
    for seed in range(4):
        draw = EpisodePerturbation.draw(
            {"object_mass": 0.5, "friction": 0.2, "lighting": 0.4}, seed
        )
        draw.apply_to_model(model, nominal)
        assert model.body_mass[puck] == pytest.approx(nominal.body_mass[puck] * draw.mass_scale)
        assert draw.mass_scale in (0.5, 1.5) and draw.friction_scale in (0.8, 1.2)
        np.testing.assert_allclose(model.geom_friction[:, 0],
                                   nominal.geom_friction[:, 0] * draw.friction_scale)  # fmt: skip
        np.testing.assert_allclose(model.light_diffuse, nominal.light_diffuse * draw.light_scale)
        assert model.body_mass[0] == nominal.body_mass[0]  # only the objects' masses


def test_frames_lose_contrast_and_gain_noise_as_stated():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (48, 64, 3)).astype(np.uint8)
    faded = EpisodePerturbation.draw({"contrast": 0.5}, 0).frame(image)
    assert faded.std() == pytest.approx(image.std() * 0.5, rel=0.02)
    flat = np.full((100, 100, 3), 128, np.uint8)
    noisy = EpisodePerturbation.draw({"pixel_noise": 10.0}, 0).frame(flat)
    assert noisy.std() == pytest.approx(10.0, rel=0.05)


def test_command_latency_delays_every_command_by_whole_servo_periods():
    def response(latency: float) -> list[float]:
        driver = MujocoUR5eDriver(command_latency=latency)
        driver.connect()
        target = driver.read_state().q + np.array([0.02, 0, 0, 0, 0, 0])
        out = []
        for _ in range(60):
            driver.servo_joint(target)
            out.append(float(driver._servo_q[0]))  # the servo's target filter, before physics
        return out

    nominal, late = response(0.0), response(0.02)  # 10 periods of 2 ms
    start = late[0]
    assert all(v == start for v in late[:10])
    np.testing.assert_allclose(late[10:], nominal[:50], atol=1e-12)
    with pytest.raises(Exception, match="command_latency"):
        MujocoUR5eDriver(command_latency=-0.1)


def test_observation_latency_hands_the_policy_an_older_observation():
    nominal = UR5eTaskEnv("ur5e:push-v3", seed=2)
    late = UR5eTaskEnv("ur5e:push-v3", seed=2, randomize="observation_latency=0.2")
    action = np.array([0.0, 1.0, 0.0, -1.0])  # the hand moves: observations change every step
    seen = [nominal.reset()]
    delayed = [late.reset()]
    for _ in range(6):
        seen.append(nominal.step(action).obs)
        delayed.append(late.step(action).obs)
    for t in range(2, 7):
        np.testing.assert_allclose(delayed[t], seen[t - 2], atol=1e-6)


def test_truth_observations_refuse_camera_perturbations_and_dropout_is_survived():
    with pytest.raises(ConfigError, match="act on the camera"):
        UR5eTaskEnv("ur5e:push-v3", seed=0, randomize="dropout=0.1")
    with pytest.raises(ConfigError, match="sees no markers"):
        UR5eTaskEnv("ur5e:push-v3", seed=0, perception="camera", randomize="dropout=1").reset()
    env = UR5eTaskEnv("ur5e:push-v3", seed=0, perception="camera", randomize="dropout=0.5")
    obs = env.reset()  # frames while the arm holds, until every marker has been seen
    assert obs.shape == (12,) and env.last_info["randomization"]["randomize"] == "dropout=0.5"
    env.close()


def test_ecd_eval_randomizes_every_episode_and_records_the_draw(tmp_path):
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    out = tmp_path / "table.json"
    result = CliRunner().invoke(app, [
        "eval", "--robot", "ur5e-sim", "--policy", "scripted", "--tasks", "push-v3",
        "--episodes", "1", "--seed", "7000", "--randomize", "object_mass=0.2,servo_lag=0.08",
        "--out", str(out),
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    record = json.loads(out.read_text())
    # One command, three columns: nominal UR5e, perturbed UR5e, Meta-World.
    summary = record["tasks"][0]["summary"]
    assert {"ur5e_sim_success", "ur5e_sim_randomized_success", "metaworld_success"} <= set(summary)
    assert "randomization" not in record["tasks"][0]["episodes"][0]  # the nominal run
    perturbed = record["randomized"]
    assert perturbed["randomize"] == "object_mass=0.2,servo_lag=0.08"
    row = perturbed["tasks"][0]["episodes"][0]
    assert row["randomization"]["mass_scale"] in (0.8, 1.2)
    assert "object_mass=0.2,servo_lag=0.08" in result.output  # the perturbed column's title
    refused = CliRunner().invoke(
        app, ["eval", "--policy", "cw10-ecd", "--randomize", "dropout=0.1"]
    )
    assert refused.exit_code != 0 and "use --robot ur5e-sim" in refused.output


@pytest.mark.parametrize("task", ["push-wall-v3", "hammer-v3", "shelf-place-v3"])
def test_table_height_moves_the_table_and_everything_on_it_but_not_the_arm(task):
    model = build_scene(task)
    scene = task_scene(task)
    nominal = NominalModel.of(model, scene)
    state = sample_task_state(scene, np.random.default_rng(0))

    def settled(draw: EpisodePerturbation | None) -> tuple[mujoco.MjData, TaskState]:
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
        placed, lift = state, 0.0
        if draw is not None:
            draw.apply_to_model(model, nominal)
            placed, lift = draw.on_table(state), draw.table_offset
        else:
            nominal.restore(model)
        place(model, data, scene, placed, lift)
        data.ctrl[:] = data.qpos[: model.nu]  # hold the arm where it is
        mujoco.mj_step(model, data, 200)
        return data, placed

    base, _ = settled(None)
    draw = EpisodePerturbation.draw({"table_height": 20.0}, 1)
    assert abs(draw.table_offset) == pytest.approx(0.020)
    lifted, placed = settled(draw)
    dz = draw.table_offset
    np.testing.assert_allclose(placed.goal - state.goal, [0, 0, dz])
    for name in [o.name for o in scene.objects]:  # at rest on the moved table, not fallen
        body = model.body(name).id
        assert lifted.xpos[body][2] - base.xpos[body][2] == pytest.approx(dz, abs=2e-3)
    goal = model.body("goal").id  # the goal marker lies on the moved table, not inside it
    assert lifted.xpos[goal][2] - base.xpos[goal][2] == pytest.approx(dz)
    for box in ["table", *(box.name for box in scene.statics)]:
        geom = model.geom(box).id
        assert lifted.geom_xpos[geom][2] - base.geom_xpos[geom][2] == pytest.approx(dz)
    arm = model.body("base").id
    np.testing.assert_allclose(lifted.xpos[arm], base.xpos[arm])
    assert "table_offset_mm" in draw.describe()
    # The perception sees every marker on a raised table (its goal marker was once buried).
    env = UR5eTaskEnv(f"ur5e:{task}", seed=2, perception="camera", randomize="table_height=5")
    raised = 0
    for _ in range(6):
        assert env.reset().shape == (12,)
        raised += env._draw.table_offset > 0
    assert raised  # (seed 2's draws: both signs)
    nominal.restore(model)
    np.testing.assert_array_equal(model.body_pos, nominal.body_pos)


def test_a_stop_on_the_way_to_the_start_is_that_episodes_failure_not_the_end_of_the_run():
    from ecd_robot.deploy.policies import scripted_policy
    from ecd_robot.deploy.sim import SimDeployment

    # 0.1 s of command latency: the arm lags its commands enough to trip the tracking monitor
    # while moving to hammer's start.
    late = {"command_latency": 0.1}
    deployment = SimDeployment("hammer-v3", scripted_policy("hammer-v3"), max_steps=5,
                               randomize=late)  # fmt: skip
    try:
        result = deployment.run_episode(5000)
    finally:
        deployment.close()
    assert (result.ended_by, result.steps, result.success) == ("safety", 0, False)
    assert "tracking_error" in [e.rule for e in result.events if e.action == "stop"]
    # The environment drives its start with a nominal servo: the same latency cannot stop it.
    env = UR5eTaskEnv("ur5e:hammer-v3", seed=0, randomize=late)
    assert env.reset().shape == (12,)
