"""Deployment on the real setup: the UR5e through ur_rtde and the camera through OpenCV, the
hardware episodes of `ecd deploy --hardware` and the hand-guided calibration of `ecd calibrate
--hardware`. One place, so the commands read the same and tests can put the controller double
and a recorded image sequence behind them. Nothing here builds a MuJoCo scene.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ecd_robot.control.control import ControlConfig, ControlStack
from ecd_robot.control.safety import SafetyLayer
from ecd_robot.deploy.loop import LoopOutcome, run_deployment_episode
from ecd_robot.deploy.policies import ActionFn
from ecd_robot.drivers.base import RobotDriver
from ecd_robot.drivers.rtde_driver import RtdePoseReader, RtdeUR5eDriver
from ecd_robot.errors import EcdError
from ecd_robot.perception.calibration import (
    Calibration,
    calibrate_from_views,
    capture_views,
    load_calibration,
)
from ecd_robot.perception.camera import CameraModel, OpenCVCamera
from ecd_robot.world.calibration_files import calibration_output
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, task_scene

# The real camera's calibration, in the calibration directory (`--calibration` names another).
HARDWARE_CALIBRATION_NAME = "hardware_camera"


def hardware_calibration_path() -> Path:
    return calibration_output(HARDWARE_CALIBRATION_NAME)


class FrameSource(Protocol):
    def read(self) -> np.ndarray: ...  # one RGB frame

    def close(self) -> None: ...


def open_driver(host: str) -> RtdeUR5eDriver:
    return RtdeUR5eDriver(host)


def open_pose_reader(host: str) -> RtdePoseReader:
    return RtdePoseReader(host)


def open_camera(source: str) -> OpenCVCamera:
    """A device index ("0") or anything OpenCV opens (a file, "frames/%03d.png", a URL)."""
    return OpenCVCamera(int(source) if source.isdigit() else source, IMAGE_WIDTH, IMAGE_HEIGHT)


def hardware_camera(path: Path | None, rig: str) -> CameraModel:
    """The real camera's calibration (default `hardware_calibration_path()`), refused if missing,
    foreign or made for another rig."""
    path = path or hardware_calibration_path()
    return load_calibration(path, "scene_camera", (IMAGE_WIDTH, IMAGE_HEIGHT), rig).camera


@dataclass
class HardwareDeployment:
    """The same loop on the real UR5e (`RtdeUR5eDriver`) and a real camera (`OpenCVCamera`).

    Dry run unless `live`: every stage runs on real images and the arm's real state, and the
    driver only idles (nothing is sent, the gripper untouched). Nothing measures success on a
    real arm; episodes run to the step limit or stop, and the operator judges the outcome."""

    task: str
    policy: ActionFn
    driver: RobotDriver  # RtdeUR5eDriver(host), or a test double behind it
    camera: FrameSource  # OpenCVCamera on the real arm
    calibration: CameraModel
    live: bool = False
    max_steps: int = 200
    policy_hz: float = 10.0
    record_path: Path | None = None
    policy_info: dict = field(default_factory=dict)
    press_limit: float | None = None  # `ControlConfig.press_limit`: None, off

    def run_episode(self) -> LoopOutcome:
        info = {
            "task": self.task, "robot": "ur5e", "live": self.live,
            "policy_hz": self.policy_hz, "max_steps": self.max_steps,
            "press_limit": self.press_limit, **self.policy_info,
        }  # fmt: skip
        control = ControlConfig(policy_hz=self.policy_hz, press_limit=self.press_limit)
        with self.driver:
            stack = ControlStack(self.driver, SafetyLayer(), control, dry_run=not self.live)
            outcome, _ = run_deployment_episode(
                stack, task_scene(self.task), self.camera.read, self.calibration, self.policy,
                max_steps=self.max_steps, policy_hz=self.policy_hz,
                # a dry run moves nothing: the arm stays where the operator put it
                go_to_start=self.live, recording=self.record_path, info=info,
            )  # fmt: skip
        return outcome


def hardware_episodes(
    task: str,
    policy: ActionFn,
    *,
    robot_ip: str,
    camera_source: str,
    calibration: CameraModel,
    live: bool,
    episodes: int,
    max_steps: int,
    policy_hz: float,
    record_dir: Path | None = None,
    policy_info: dict | None = None,
    press_limit: float | None = None,
    between_episodes: Callable[[int], None] = lambda episode: None,
    on_episode: Callable[[dict], None] = lambda row: None,
) -> list[dict]:
    """`episodes` hardware episodes, a fresh connection and camera each; before every episode
    after the first, `between_episodes(i)` lets the operator reset the scene. Returns one row
    per episode (what `ecd deploy --hardware --json` writes), each also given to `on_episode`."""
    rows = []
    for episode in range(episodes):
        if episode:
            between_episodes(episode)
        source = open_camera(camera_source)
        recording = None if record_dir is None else record_dir / f"{task}-{episode:03d}.mcap"
        try:
            outcome = HardwareDeployment(
                task, policy, open_driver(robot_ip), source, calibration, live=live,
                max_steps=max_steps, policy_hz=policy_hz, record_path=recording,
                policy_info=policy_info or {}, press_limit=press_limit,
            ).run_episode()  # fmt: skip
        finally:
            source.close()
        rows.append({
            "episode": episode, "steps": outcome.steps, "ended_by": outcome.ended_by,
            "perception_ms": round(outcome.perception_ms, 2),
            "stops": sorted({e.rule for e in outcome.events if e.action == "stop"}), "live": live,
            "recording": None if recording is None else str(recording),
        })  # fmt: skip
        on_episode(rows[-1])
    return rows


def calibrate_hardware(
    robot_ip: str | None,
    camera_source: str,
    views: int,
    rig: str,
    before_each: Callable[[int], None],
) -> Calibration:
    """Hand-guided calibration of the real camera: before each view `before_each(i)` lets the
    operator move the arm (freedrive or pendant; ecd sends no motion), then a frame and the
    arm's pose are taken together."""
    if robot_ip is None:
        raise EcdError("--hardware needs --robot-ip (the UR5e's address)")
    reader = open_pose_reader(robot_ip)
    camera = open_camera(camera_source)
    try:
        captured = capture_views(reader.tcp_pose, camera.read, views, before_each)
    finally:
        camera.close()
        reader.close()
    return calibrate_from_views(captured, "scene_camera", rig)
