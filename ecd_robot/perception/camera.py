"""Pinhole camera models and the real frame source (`OpenCVCamera`). A simulated camera's true
model and its renders are in `sim.camera`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecd_robot.errors import EcdError


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics K (3x3), distortion (OpenCV order), image size, and T_base_cam (4x4)."""

    K: np.ndarray
    dist: np.ndarray
    width: int
    height: int
    T_base_cam: np.ndarray


class CameraError(EcdError):
    """A camera that cannot be opened or stops delivering frames."""


class OpenCVCamera:
    """A real camera through OpenCV's VideoCapture: a device index (0, 1, ...) or anything
    VideoCapture opens (a video file, an image sequence such as "frames/%03d.png", a stream
    URL). Frames come back as RGB at the requested size, or the camera is refused."""

    def __init__(self, source: int | str, width: int, height: int) -> None:
        import cv2

        self.source, self.width, self.height = source, width, height
        self.capture = cv2.VideoCapture(source)
        if not self.capture.isOpened():
            raise CameraError(
                f"cannot open camera {source!r}: check the device index (ls /dev/video*), the "
                "cable and that no other program holds it"
            )
        self.capture.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self.capture.set(cv2.CAP_PROP_FRAME_HEIGHT, height)

    def read(self) -> np.ndarray:
        import cv2

        ok, frame = self.capture.read()
        if not ok or frame is None:
            raise CameraError(f"camera {self.source!r} delivered no frame (unplugged or ended?)")
        if frame.shape[:2] != (self.height, self.width):
            raise CameraError(
                f"camera {self.source!r} gives {frame.shape[1]}x{frame.shape[0]} frames, not the "
                f"{self.width}x{self.height} the calibration and the detector expect"
            )
        return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        self.capture.release()
