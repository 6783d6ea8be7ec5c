"""UR5e task scenes, ArUco perception on rendered images, the observation builder, and one
short closed-loop episode through the whole deployment pipeline."""

import mujoco
import numpy as np
import pytest

from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.sim import SimDeployment
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.sim.camera import SimCamera, sim_camera_truth
from ecd_robot.sim.scenes import build_scene, object_position_mw, place, task_success
from ecd_robot.world.frames import base_to_mw, mw_to_base
from ecd_robot.world.tasks import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    TASKS,
    SceneError,
    TaskState,
    sample_task_state,
    success,
    task_scene,
)
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW


def test_frames_round_trip_and_the_mapped_region_fits_the_workspace():
    p = np.array([0.07, 0.81, 0.12])
    np.testing.assert_allclose(base_to_mw(mw_to_base(p)), p)
    for corner in ([-0.15, 0.5, 0.05], [0.15, 0.95, 0.3]):
        base = mw_to_base(corner)
        assert (base >= np.array(WORKSPACE_LOW) - 1e-9).all()
        assert (base <= np.array(WORKSPACE_HIGH) + 1e-9).all()


@pytest.mark.parametrize("task", sorted(TASKS))
def test_scene_builds_and_the_object_rests_where_placed(task):
    scene = task_scene(task)
    model = build_scene(task)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    state = sample_task_state(scene, np.random.default_rng(0))
    assert np.linalg.norm(state.goal[:2] - state.obj[:2]) >= scene.min_goal_distance
    place(model, data, scene, state)
    for _ in range(250):
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(object_position_mw(model, data, scene), state.obj, atol=2e-3)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_success_fires_on_a_hand_made_success_state(task):
    scene = task_scene(task)
    model = build_scene(task)
    data = mujoco.MjData(model)
    state = sample_task_state(scene, np.random.default_rng(1))
    place(model, data, scene, state)
    assert not success(scene, object_position_mw(model, data, scene), state.goal)
    if scene.success_joint is not None:  # hammer: the nail driven in, not the hammer placed
        assert not task_success(model, data, scene, state)[0]
        data.qpos[model.joint(scene.success_joint).qposadr[0]] = scene.success_joint_min + 0.005
        mujoco.mj_forward(model, data)
        assert task_success(model, data, scene, state)[0]
        return
    at_goal = state.goal.copy()
    # The object resting at the goal: on the table, or on the shelf's board.
    at_goal[2] = scene.goal_surface_z + scene.objects[0].resting_z
    place(model, data, scene, TaskState(at_goal, state.goal))
    for _ in range(250):  # and it stays there
        mujoco.mj_step(model, data)
    assert success(scene, object_position_mw(model, data, scene), state.goal)
    assert task_success(model, data, scene, state)[0]


def test_unknown_scene_task_lists_the_supported_ones():
    with pytest.raises(SceneError, match="push-v3"):
        task_scene("reach-v3")


def detector_for(scene):
    return MarkerDetector(scene.marker_sides(), scene.marker_normals())


def test_aruco_positions_on_rendered_images_are_within_5mm_and_fast_enough():
    task = "push-v3"
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    detector = detector_for(scene)
    rng = np.random.default_rng(0)
    errors, goal_errors = [], []
    try:
        for _ in range(12):
            mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
            state = sample_task_state(scene, rng)
            place(model, data, scene, state)
            builder = ObservationBuilder(scene)
            cam = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
            builder.update(detector.detect(camera.render(data), cam), now=0.0)
            assert builder.status(0.0)[0] == "ok"
            obs = builder.observation(data.site("tcp").xpos)
            errors.append(np.linalg.norm(obs[3:6] - object_position_mw(model, data, scene)))
            goal_errors.append(np.linalg.norm(obs[9:11] - state.goal[:2]))
            np.testing.assert_allclose(obs[6:9], 0.0)  # no second object: zero padding
            np.testing.assert_allclose(obs[0:3], base_to_mw(data.site("tcp").xpos), atol=1e-9)
    finally:
        camera.close()
    assert np.median(errors) <= 0.005 and np.median(goal_errors) <= 0.005


def test_an_unseen_marker_is_held_then_refused():
    scene = task_scene("push-v3")
    builder = ObservationBuilder(scene, stop_after=1.0)
    assert builder.status(0.0)[0] == "stop"  # never seen: nothing to hold
    seen = {}
    from ecd_robot.perception.aruco import MarkerPose

    for marker_id in scene.marker_sides():
        seen[marker_id] = MarkerPose(marker_id, np.eye(4), 0.1)
    builder.update(seen, now=0.0)
    assert builder.status(0.0)[0] == "ok"
    builder.update({scene.goal_marker_id: seen[scene.goal_marker_id]}, now=0.5)
    status, missing = builder.status(0.5)
    assert status == "hold" and missing == [scene.objects[0].name]
    builder.update({scene.goal_marker_id: seen[scene.goal_marker_id]}, now=1.6)
    assert builder.status(1.6)[0] == "stop"
    # The goal, fixed to the table, is held longer: the arm covers it when it gets there.
    objects_only = {i: pose for i, pose in seen.items() if i != scene.goal_marker_id}
    builder.update(objects_only, now=4.0)
    assert builder.status(4.0) == ("hold", ["goal"])
    builder.update(objects_only, now=6.7)
    assert builder.status(6.7) == ("stop", ["goal"])


def test_one_short_closed_loop_episode_of_the_scripted_expert():
    deployment = SimDeployment("push-v3", scripted_policy("push-v3"), max_steps=30)
    try:
        result = deployment.run_episode(seed=0)
    finally:
        deployment.close()
    assert result.steps == 30 and result.ended_by == "steps"
    assert 0 < result.perception_ms < 50
    assert not [e for e in result.events if e.action == "stop"]
    # Each episode starts where Meta-World's do (the hand at hand_init_pos, gripper open) ...
    first, last = result.observations[0], result.observations[-1]
    np.testing.assert_allclose(first[0:3], task_scene("push-v3").hand_start_mw, atol=0.005)
    # ... then the expert centres the hand over the puck and lowers it: the pipeline did that.
    assert np.linalg.norm(last[0:2] - last[3:5]) < 0.02 < np.linalg.norm(first[0:2] - first[3:5])
    assert last[2] < first[2] - 0.1


@pytest.mark.parametrize("task", ["hammer-v3", "push-v3", "push-wall-v3", "shelf-place-v3"])
def test_every_episode_starts_where_meta_worlds_hand_starts(task):
    """A learned policy never saw the UR5e's home pose: the start point must be Meta-World's
    own hand_init_pos for the task, reached with the gripper open before the policy acts."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    scene = task_scene(task)
    hand_init = ALL_V3_ENVIRONMENTS[task]().init_config["hand_init_pos"]
    np.testing.assert_allclose(scene.hand_start_mw, hand_init, atol=1e-9)
    seen = []

    def policy(obs):
        seen.append((obs.copy(), deployment.driver.finger_opening()))
        return np.zeros(4)

    deployment = SimDeployment(task, policy, max_steps=1)
    try:
        deployment.run_episode(seed=3)
    finally:
        deployment.close()
    ((obs, opening),) = seen
    np.testing.assert_allclose(obs[0:3], hand_init, atol=0.005)
    assert opening > desc.FINGER_TRAVEL - 0.002  # fully open, as Meta-World resets it


def test_deploy_cli_refuses_without_calibration_and_runs_a_short_episode(tmp_path):
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    runner = CliRunner()
    base = ["deploy", "--task", "push-v3", "--policy", "scripted", "--sim"]
    refused = runner.invoke(app, [*base, "--calibration", str(tmp_path / "none.yaml")])
    assert refused.exit_code == 1 and "ecd calibrate" in refused.output
    unknown = runner.invoke(app, [*base[:2], "reach-v3", *base[3:], "--ground-truth-calibration"])
    assert unknown.exit_code == 1 and "push-wall-v3" in unknown.output
    out = tmp_path / "deploy.json"
    ran = runner.invoke(app, [*base, "--ground-truth-calibration", "--max-steps", "15",
                              "--json", str(out), "--press-limit", "40",
                              "--record-dir", str(tmp_path / "rec")])  # fmt: skip
    assert ran.exit_code == 0, ran.output
    import json

    from ecd_robot.recording.reader import load_episode

    episode = json.loads(out.read_text())["episodes"][0]
    assert episode["steps"] == 15 and episode["perception_ms"] > 0
    recorded = load_episode(episode["recording"])  # every deployed episode is recorded
    assert recorded.observations()[1].shape == (15, 12) and not recorded.problems
    assert recorded.episode_info["policy"].startswith("scripted")
    assert recorded.episode_info["press_limit"] == 40.0  # the stack's setting, recorded


def test_a_nan_action_stops_the_episode_without_moving_the_arm():
    deployment = SimDeployment("push-v3", lambda obs: np.full(4, np.nan), max_steps=5)
    try:
        result = deployment.run_episode(seed=0)
    finally:
        deployment.close()
    assert result.ended_by == "safety" and result.steps == 1
    assert [e.rule for e in result.events if e.action == "stop"] == ["invalid_action"]


def _turned(camera, degrees: float):
    """The camera model turned about the camera's x axis: a tripod tipped since calibration."""
    import dataclasses

    from scipy.spatial.transform import Rotation

    pose = camera.T_base_cam.copy()
    pose[:3, :3] = pose[:3, :3] @ Rotation.from_euler("x", degrees, degrees=True).as_matrix()
    return dataclasses.replace(camera, T_base_cam=pose)


def test_the_first_frame_accepts_a_fitting_camera_and_names_a_tipped_one():
    from ecd_robot.perception.plausibility import first_frame_problems

    task = "push-v3"
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    place(model, data, scene, sample_task_state(scene, np.random.default_rng(4)))
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    try:
        image = camera.render(data)
    finally:
        camera.close()
    truth = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    detector = detector_for(scene)
    assert first_frame_problems(detector.detect(image, truth), scene) == []
    for degrees, word in ((3.0, "above"), (-3.0, "below")):
        problems = first_frame_problems(detector.detect(image, _turned(truth, degrees)), scene)
        assert any(f"cm {word} the surface it lies on" in p for p in problems), problems


def test_a_tipped_camera_stops_the_episode_before_the_first_command():
    from ecd_robot.deploy.sim import calibrated_camera

    tipped = _turned(calibrated_camera("push-v3"), 3.0)
    deployment = SimDeployment(
        "push-v3", scripted_policy("push-v3"), max_steps=20, calibration=tipped
    )
    try:
        result = deployment.run_episode(seed=0)
    finally:
        deployment.close()
    assert result.ended_by == "calibration" and result.steps == 1 and not result.success
    stops = [e for e in result.events if e.action == "stop"]
    assert [e.rule for e in stops] == ["calibration"]
    assert "goal marker" in stops[0].detail and "recalibrate" in stops[0].detail
    assert result.observations == []  # the policy never acted


def _untrained_policy(path, tasks):
    from ecd_robot.policy import PolicyMeta, identity_normalisation, save_policy
    from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

    spec = NetworkSpec(12, 4, len(tasks), hidden_size=16, hidden_layers=2)
    mean, std = identity_normalisation(12)
    save_policy(path, MultiHeadActor(spec), PolicyMeta(tuple(tasks), "cw12", spec, mean, std))
    return path


def test_eval_on_the_simulated_ur5e_puts_both_rows_side_by_side(tmp_path):
    import json

    from typer.testing import CliRunner

    from ecd_robot.cli import app

    runner = CliRunner()
    policy = _untrained_policy(tmp_path / "policy.pt", ["reach-v3", "push-v3"])
    out = tmp_path / "table.json"
    ran = runner.invoke(app, ["eval", "--robot", "ur5e-sim", "--policy", str(policy),
                              "--episodes", "1", "--ground-truth-calibration",
                              "--out", str(out)])  # fmt: skip
    assert ran.exit_code == 0, ran.output
    assert "UR5e (sim) success" in ran.output and "Meta-World success" in ran.output
    record = json.loads(out.read_text())
    # Only the policy's tasks that have a UR5e scene run; reach-v3 has none.
    [push] = record["tasks"]
    assert push["summary"]["task"] == "push-v3" and push["summary"]["episodes"] == 1
    assert {"ur5e_sim_success", "metaworld_success"} <= set(push["summary"])
    assert push["episodes"][0]["steps"] >= 1


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--robot", "ur5e-sim", "--policy", "scripted", "--tasks", "reach-v3"], "push-wall-v3"),
        (["--robot", "ur5e-sim", "--policy", "POLICY", "--tasks", "shelf-place-v3"], "no head"),
        (["--robot", "ur5e-sim", "--policy", "OTHER"], "has a UR5e scene"),
        (["--robot", "sawyer", "--policy", "POLICY"], "ur5e-sim"),
        (["--policy", "scripted"], "--robot ur5e-sim"),
        (["POLICY", "--policy", "POLICY"], "once"),
    ],
)
def test_eval_on_the_ur5e_refuses_bad_input_before_running(tmp_path, args, message):
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    policy = _untrained_policy(tmp_path / "policy.pt", ["push-v3"])
    other = _untrained_policy(tmp_path / "other.pt", ["reach-v3"])
    args = [str(policy) if a == "POLICY" else str(other) if a == "OTHER" else a for a in args]
    result = CliRunner().invoke(app, ["eval", *args, "--ground-truth-calibration"])
    assert result.exit_code == 1 and message in result.output, result.output
    assert "Traceback" not in result.output


def test_the_nominal_normal_resolves_the_two_fold_pose_ambiguity_of_a_small_marker():
    import cv2

    from ecd_robot.perception.aruco import marker_object_points
    from ecd_robot.perception.camera import CameraModel

    # A 28 mm marker lying flat 0.7 m from the camera, seen at 50 degrees: the two IPPE poses
    # reproject within a small fraction of a pixel of each other once corners carry noise.
    camera = CameraModel(np.array([[660.0, 0, 320], [0, 660.0, 240], [0, 0, 1]]), np.zeros(5),
                         640, 480, np.eye(4))  # fmt: skip
    side = 0.028
    tilt = np.radians(50.0)
    R = cv2.Rodrigues(np.array([tilt, 0.0, 0.0]))[0]  # marker frame in the camera frame
    t = np.array([0.0, 0.0, 0.7])
    image, _ = cv2.projectPoints(marker_object_points(side), cv2.Rodrigues(R)[0], t, camera.K,
                                 camera.dist)  # fmt: skip
    true_normal = R[:, 2]
    rng = np.random.default_rng(0)
    picked_wrong, plain_wrong = 0, 0
    for _ in range(200):
        noisy = image.reshape(4, 2) + rng.normal(0, 0.3, (4, 2))
        with_prior = MarkerDetector({1: side}, {1: true_normal})._pose(
            noisy, side, camera, true_normal
        )
        plain = MarkerDetector({1: side})._pose(noisy, side, camera, None)
        picked_wrong += with_prior[0][:3, 2] @ true_normal < np.cos(np.radians(20))
        plain_wrong += plain[0][:3, 2] @ true_normal < np.cos(np.radians(20))
    assert picked_wrong == 0
    assert plain_wrong > 0  # without the prior, the flipped pose wins sometimes


def test_the_policy_sees_the_hand_where_the_task_puts_meta_worlds_hand_point():
    from ecd_robot.perception.aruco import MarkerPose

    tcp = np.array([-0.1, 0.45, 0.07])
    for task, above in (("push-v3", 0.0), ("hammer-v3", 0.008)):
        scene = task_scene(task)
        assert scene.hand_above_tcp == above
        builder = ObservationBuilder(scene)
        builder.update({i: MarkerPose(i, np.eye(4), 0.1) for i in scene.marker_sides()}, now=0.0)
        hand = builder.observation(tcp)[0:3]
        np.testing.assert_allclose(hand, base_to_mw(tcp) + np.array([0.0, 0.0, above]), atol=1e-6)


def _plate_corners(model: mujoco.MjModel, data: mujoco.MjData, geom: str) -> list[np.ndarray]:
    plate = model.geom(geom)
    centre, rotation = data.geom_xpos[plate.id], data.geom_xmat[plate.id].reshape(3, 3)
    half = plate.size[0]
    return [centre + rotation @ np.array([sx * half, sy * half, 0.0])
            for sx in (-1, 1) for sy in (-1, 1)]  # fmt: skip


def _pixels_inside(camera, points: list[np.ndarray]) -> float:
    """How far the nearest of `points` projects inside the image border (negative: outside)."""
    to_cam = np.linalg.inv(camera.T_base_cam)
    margins = []
    for p in points:
        q = to_cam[:3, :3] @ p + to_cam[:3, 3]
        u, v = (camera.K @ (q / q[2]))[:2]
        margins.append(min(u, camera.width - u, v, camera.height - v))
    return min(margins)


@pytest.mark.parametrize("task", sorted(TASKS))
def test_the_camera_frames_every_marker_wherever_the_task_puts_it(task):
    """Each rig keeps every marker plate whole inside its frame at every corner of the object's
    and the goal's placement ranges, the objects at rest and lifted 10 cm (the hammer is lifted
    that much to the nail). The first hammer rig put the head at the frame's edge at one corner
    and lost it from view when it was lifted (a tenth of Table IV's hammer episodes)."""
    import itertools

    scene = task_scene(task)
    model = build_scene(task)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    free = scene.objects[0]
    lift_adr = model.joint(f"{free.name}_joint").qposadr[0] + 2
    worst = {}
    ranges = zip(scene.obj_low, scene.obj_high, strict=True)
    goals = zip(scene.goal_low, scene.goal_high, strict=True)
    for corner, goal, lift in itertools.product(
        itertools.product(*ranges), itertools.product(*goals), (0.0, 0.1)
    ):
        obj = np.array(corner, float)
        obj[2] = free.resting_z
        place(model, data, scene, TaskState(obj, np.array(goal, float)))
        data.qpos[lift_adr] += lift
        mujoco.mj_forward(model, data)
        camera = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
        plates = ["goal_marker"] + [f"{o.name}_marker_{m.marker_id}" for o in scene.objects
                                    for m in o.markers]  # fmt: skip
        for plate in plates:
            inside = _pixels_inside(camera, _plate_corners(model, data, plate))
            worst[plate] = min(worst.get(plate, np.inf), inside)
    assert min(worst.values()) > 20, worst


def test_rigid_pose_recovers_a_pose_from_points_spread_over_an_object():
    import cv2

    from ecd_robot.perception.aruco import rigid_pose
    from ecd_robot.perception.camera import CameraModel

    K = np.array([[660.0, 0, 320], [0, 660.0, 240], [0, 0, 1]])
    camera = CameraModel(K, np.zeros(5), 640, 480, np.eye(4))
    rotation, _ = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))
    truth = np.eye(4)
    truth[:3, :3], truth[:3, 3] = rotation, [0.05, -0.02, 0.7]
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (12, 3))
    in_cam = points @ rotation.T + truth[:3, 3]
    pixels = (in_cam / in_cam[:, 2:]) @ K.T
    pose, rms = rigid_pose(points, pixels[:, :2], camera)
    np.testing.assert_allclose(pose, truth, atol=1e-6)
    assert rms < 1e-6


def test_the_hammer_is_located_by_one_fit_over_its_markers_and_a_misread_one_falls_back():
    """The hammer's three markers (head top, head front, handle) are fitted as one pattern; a
    fit that does not reproject (one marker's corners misread) is refused for the votes."""
    import dataclasses

    scene = task_scene("hammer-v3")
    model = build_scene("hammer-v3")
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    place(model, data, scene, sample_task_state(scene, np.random.default_rng(5002)))
    mujoco.mj_forward(model, data)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    try:
        cam = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
        seen = MarkerDetector(scene.marker_sides(), scene.marker_normals()).detect(
            camera.render(data), cam
        )
    finally:
        camera.close()
    assert {1, 2, 4} <= set(seen)
    truth = data.body("hammer").xpos

    def located(detections, with_camera=True) -> np.ndarray:
        builder = ObservationBuilder(scene)
        builder.update(detections, 0.0, cam if with_camera else None)
        return builder.tracks["hammer"].position

    fitted = located(seen)
    assert np.linalg.norm(fitted - truth) < 0.003
    # The fit reads the corners, not the per-marker poses the votes use: every corner moved by
    # one pixel moves the fit (by about a millimetre), the votes not at all.
    shifted = {i: dataclasses.replace(m, corners=m.corners + 1.0) for i, m in seen.items()}
    assert np.linalg.norm(located(shifted) - fitted) > 5e-4
    np.testing.assert_allclose(
        located(shifted, with_camera=False), located(seen, with_camera=False)
    )
    misread = dict(seen)
    misread[4] = dataclasses.replace(seen[4], corners=seen[4].corners + np.array([15.0, 0.0]))
    np.testing.assert_allclose(located(misread), located(misread, with_camera=False))


def test_small_far_markers_are_confirmed():
    """Push-wall, seed 5000, at the start pose: the puck's two markers (about 22 px a side) are
    found by the coarse pass, and OpenCV's AprilTag refinement at their own size confirmed
    neither (the episode stopped at its first step). The edge fit confirms both."""
    from ecd_robot.control.control import ControlConfig, ControlStack
    from ecd_robot.control.safety import SafetyLayer
    from ecd_robot.deploy.loop import move_to_start

    deployment = SimDeployment("push-wall-v3", scripted_policy("push-wall-v3"))
    try:
        deployment.driver.connect()
        state = sample_task_state(deployment.scene, np.random.default_rng(5000))
        place(deployment.model, deployment.driver.data, deployment.scene, state)
        stack = ControlStack(deployment.driver, SafetyLayer(), ControlConfig())
        stack.start()
        move_to_start(stack, deployment.scene)
        image, camera = deployment.camera.render(deployment.driver.data), deployment.camera_model()
    finally:
        deployment.close()
    scene = task_scene("push-wall-v3")
    puck = {m.marker_id for m in scene.objects[0].markers}
    assert puck <= set(MarkerDetector(scene.marker_sides()).detect(image, camera))


def test_a_held_object_moves_with_the_hand_while_unseen_and_only_while_held():
    """The fingers cover the puck's top marker and the push-wall's wall hides the other while
    the puck is carried past it: held, it follows the hand (5 s at most); released, or never
    near the hand, it keeps the normal 1 s hold."""
    from ecd_robot.perception.aruco import MarkerPose

    scene = task_scene("push-wall-v3")
    puck = scene.objects[0]
    top = puck.markers[0]

    def seen_at(origin: np.ndarray) -> dict:
        pose = np.eye(4)
        pose[:3, 3] = origin - puck.marker_offset(top)  # a marker that votes for `origin`
        goal = np.eye(4)
        goal[:3, 3] = [-0.2, 0.8, 0.0]
        return {top.marker_id: MarkerPose(top.marker_id, pose, 0.1),
                scene.goal_marker_id: MarkerPose(scene.goal_marker_id, goal, 0.1)}  # fmt: skip

    goal_only = lambda frame: {scene.goal_marker_id: frame[scene.goal_marker_id]}  # noqa: E731
    obj, tcp = np.array([-0.1, 0.5, 0.02]), np.array([-0.1, 0.5, 0.055])
    held = ObservationBuilder(scene)
    held.update(seen_at(obj), 0.0)
    held.follow_grasp(tcp, holding=True, now=0.0)
    for step in range(1, 31):  # 3 s carried 0.15 m along -x, the puck unseen throughout
        now, hand = 0.1 * step, tcp + np.array([-0.005 * step, 0.0, 0.0])
        held.update(goal_only(seen_at(obj)), now)
        held.follow_grasp(hand, holding=True, now=now)
        assert held.status(now)[0] == "hold"
    carried = obj + np.array([-0.15, 0.0, 0.0])
    np.testing.assert_allclose(held.tracks["obj"].position, carried, atol=1e-9)
    held.update(goal_only(seen_at(obj)), 5.1)
    held.follow_grasp(hand, holding=True, now=5.1)
    assert held.status(5.1)[0] == "stop"  # never fed an estimate older than 5 s

    released = ObservationBuilder(scene)
    released.update(seen_at(obj), 0.0)
    released.follow_grasp(tcp, holding=True, now=0.0)
    released.update(goal_only(seen_at(obj)), 1.5)
    released.follow_grasp(tcp + np.array([0.1, 0.0, 0.0]), holding=False, now=1.5)
    assert released.status(1.5)[0] == "stop"
    np.testing.assert_allclose(released.tracks["obj"].position, obj)

    far = ObservationBuilder(scene)  # closed 20 cm away: not this object's grasp
    far.update(seen_at(obj), 0.0)
    far.follow_grasp(tcp + np.array([0.2, 0.0, 0.0]), holding=True, now=0.0)
    far.update(goal_only(seen_at(obj)), 1.5)
    far.follow_grasp(tcp + np.array([0.3, 0.0, 0.0]), holding=True, now=1.5)
    assert far.status(1.5)[0] == "stop"
