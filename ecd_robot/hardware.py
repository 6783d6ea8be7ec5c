"""What `ecd deploy --hardware` and `ecd calibrate --hardware` open on the real setup: the UR5e
through ur_rtde and the camera through OpenCV. One place, so the commands read the same and
tests can put the controller double and a recorded image sequence behind them."""

from __future__ import annotations

from pathlib import Path

from ecd_robot.drivers.rtde_driver import RtdePoseReader, RtdeUR5eDriver
from ecd_robot.perception.camera import OpenCVCamera
from ecd_robot.sim.scenes import IMAGE_HEIGHT, IMAGE_WIDTH

# The real camera's calibration (`--calibration` names another file).
HARDWARE_CALIBRATION = Path("calibration") / "hardware_camera.yaml"


def open_driver(host: str) -> RtdeUR5eDriver:
    return RtdeUR5eDriver(host)


def open_pose_reader(host: str) -> RtdePoseReader:
    return RtdePoseReader(host)


def open_camera(source: str) -> OpenCVCamera:
    """A device index ("0") or anything OpenCV opens (a file, "frames/%03d.png", a URL)."""
    return OpenCVCamera(int(source) if source.isdigit() else source, IMAGE_WIDTH, IMAGE_HEIGHT)
