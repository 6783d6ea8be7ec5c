"""The real-arm path: `ecd calibrate --hardware` and `ecd deploy --hardware`, with the UR5e
controller double (tests/rtde_double.py) behind ur_rtde and recorded image sequences behind
OpenCV's VideoCapture, so everything but the hardware itself is the real code path."""

import json

import cv2
import mujoco
import numpy as np
import pytest
from rtde_double import FakeController
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.deploy import hardware
from ecd_robot.deploy.sim_calibration import simulated_views
from ecd_robot.drivers.rtde_driver import RtdePoseReader, RtdeUR5eDriver
from ecd_robot.perception.calibration import Calibration, capture_views
from ecd_robot.perception.camera import CameraError, OpenCVCamera
from ecd_robot.robot.kinematics import HOME_Q
from ecd_robot.sim.camera import sim_camera_truth
from ecd_robot.sim.scenes import build_scene, place
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, sample_task_state, task_scene

runner = CliRunner()


def write_sequence(directory, images) -> str:
    """Frames as PNGs that VideoCapture opens as an image sequence (lossless, like a camera)."""
    directory.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        cv2.imwrite(str(directory / f"{i:03d}.png"), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    return str(directory / "%03d.png")


def test_an_opencv_camera_reads_frames_and_refuses_bad_sources(tmp_path):
    frames = [np.full((IMAGE_HEIGHT, IMAGE_WIDTH, 3), v, np.uint8) for v in (10, 200)]
    camera = OpenCVCamera(write_sequence(tmp_path / "ok", frames), IMAGE_WIDTH, IMAGE_HEIGHT)
    assert camera.read()[0, 0, 0] == 10 and camera.read()[0, 0, 0] == 200
    with pytest.raises(CameraError, match="no frame"):
        camera.read()  # the sequence ended: a camera that stopped delivering
    camera.close()
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(str(tmp_path / "missing" / "%03d.png"), IMAGE_WIDTH, IMAGE_HEIGHT)
    small = write_sequence(tmp_path / "small", [np.zeros((240, 320, 3), np.uint8)])
    with pytest.raises(CameraError, match="320x240"):
        OpenCVCamera(small, IMAGE_WIDTH, IMAGE_HEIGHT).read()


class OperatorMovesTheArm:
    """The person in hand-guided calibration: before each pose is read, the arm is where the
    next view was taken (the controller double then reports it through RTDE receive)."""

    def __init__(self, robot: FakeController, views) -> None:
        self.robot, self.views, self.reader = robot, iter(views), None

    def __call__(self, host: str) -> RtdePoseReader:
        self.reader = RtdePoseReader(host, receive_factory=self.robot.receive_factory)
        read = self.reader.tcp_pose

        def next_pose():
            self.robot.q = np.array(next(self.views).q)
            return read()

        self.reader.tcp_pose = next_pose
        return self.reader


def test_hand_guided_calibration_of_a_real_camera_through_rtde(tmp_path, monkeypatch):
    views, truth = simulated_views("push-v3", count=20, seed=3)
    robot = FakeController()
    monkeypatch.setattr(hardware, "open_pose_reader", OperatorMovesTheArm(robot, views))
    frames = write_sequence(tmp_path / "frames", [v.image for v in views])
    out = tmp_path / "real.yaml"
    result = runner.invoke(app, ["calibrate", "--hardware", "--robot-ip", robot.host,
                                 "--camera", frames, "--views", "20", "--yes", "--rig",
                                 "tripod left", "--out", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    # No control script was uploaded: the arm stays free for freedrive.
    assert robot.names("receive.getActualTCPPose") and not robot.names("control.")
    from ecd_robot.perception.calibration import extrinsic_error, load_calibration

    loaded = load_calibration(out, "scene_camera", (IMAGE_WIDTH, IMAGE_HEIGHT), "tripod left")
    position, rotation = extrinsic_error(loaded.camera, truth)
    assert position < 0.005 and rotation < 0.5
    refused = runner.invoke(app, ["calibrate", "--hardware", "--camera", frames, "--yes"])
    assert refused.exit_code == 1 and "--robot-ip" in refused.output


def test_capture_needs_enough_views():
    with pytest.raises(Exception, match="at least 6"):
        capture_views(lambda: np.eye(4), lambda: np.zeros((2, 2, 3)), 3, lambda i: None)


@pytest.fixture()
def real_setup(tmp_path, monkeypatch):
    """A push scene as the real camera would see it with the arm at home, the controller double
    at home, and a calibration file for that camera."""
    task = "push-v3"
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    place(model, data, scene, sample_task_state(scene, np.random.default_rng(0)))
    renderer = mujoco.Renderer(model, IMAGE_HEIGHT, IMAGE_WIDTH)
    renderer.update_scene(data, camera="scene_camera")
    frames = write_sequence(tmp_path / "frames", [renderer.render()] * 12)
    renderer.close()
    truth = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    calibration = tmp_path / "hw.yaml"
    Calibration(
        truth, 0.1, 20, "scene_camera", "2026-12-13T00:00:00+00:00", "hardware camera"
    ).save(calibration)
    robot = FakeController(q=HOME_Q)

    def driver(host):
        return RtdeUR5eDriver(host, control_factory=robot.control_factory,
                              receive_factory=robot.receive_factory, io_factory=robot.io_factory,
                              clock=robot.clock)  # fmt: skip

    monkeypatch.setattr(hardware, "open_driver", driver)
    base = ["deploy", "--hardware", "--task", task, "--policy", "scripted", "--robot-ip",
            robot.host, "--camera", frames, "--calibration", str(calibration), "--max-steps",
            "5"]  # fmt: skip
    return robot, base


def test_hardware_deploy_is_a_dry_run_unless_live(real_setup, tmp_path):
    robot, base = real_setup
    out = tmp_path / "dry.json"
    result = runner.invoke(app, [*base, "--json", str(out), "--record-dir", str(tmp_path / "rec")])
    assert result.exit_code == 0, result.output
    assert "dry run" in result.output
    [episode] = json.loads(out.read_text())["episodes"]
    assert episode["steps"] == 5 and episode["ended_by"] == "steps" and episode["perception_ms"] > 0
    assert robot.names("control.__init__") and not robot.names("control.servoJ")  # nothing sent
    from ecd_robot.recording.reader import load_episode

    recorded = load_episode(episode["recording"])
    assert recorded.episode_info["live"] is False and recorded.image_count == 5
    assert recorded.joint_positions()[1].shape[0] == 5 * 50  # every servo cycle
    live = runner.invoke(app, [*base, "--live", "--yes", "--no-record"])
    assert live.exit_code == 0, live.output
    assert robot.names("control.servoJ")  # the expert's first steps, streamed to the arm


def test_hardware_deploy_refuses_what_it_cannot_run(real_setup, tmp_path):
    _, base = real_setup
    base = [*base, "--no-record"]
    no_ip = [a for a in base if a not in ("--robot-ip", "192.168.1.10")]
    result = runner.invoke(app, no_ip)
    assert result.exit_code == 1 and "--robot-ip" in result.output
    other_rig = runner.invoke(app, [*base, "--rig", "tripod right"])
    assert other_rig.exit_code == 1 and "stale" in other_rig.output
    missing = runner.invoke(app, [*base, "--calibration", str(tmp_path / "none.yaml")])
    assert missing.exit_code == 1 and "ecd calibrate" in missing.output
    both = runner.invoke(app, [*base, "--sim"])
    assert both.exit_code == 1 and "choose one" in both.output
