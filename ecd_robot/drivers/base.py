"""The contract every robot driver meets, simulated or real.

A driver owns the control clock: `servo_joint` streams one joint target and returns after one
control period (the real arm: the controller's 2 ms servo period; the simulator: one 2 ms physics
step), and `now()` is the clock that trajectories are sampled by. States carry the driver's own
timestamp and the safety flags of the controller, so the safety layer can detect a frozen stream
or a protective stop whatever the driver.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ecd_robot.errors import EcdError


class DriverError(EcdError):
    """The robot cannot be reached, is in the wrong mode, or stopped talking mid-motion."""


class ProtectiveStopError(DriverError):
    """The controller is protective-stopped; a person must clear it (never done automatically)."""


@dataclass(frozen=True)
class ServoSettings:
    """servoJ parameters (ur_rtde's docs: lookahead 0.03-0.2 s, gain 100-2000)."""

    period: float = 0.002  # s, e-Series 500 Hz
    lookahead_time: float = 0.05  # s; the arm lags its target by about this much
    gain: float = 300.0

    def __post_init__(self) -> None:
        if not 0.03 <= self.lookahead_time <= 0.2:
            raise DriverError(f"lookahead_time must be in [0.03, 0.2] s, got {self.lookahead_time}")
        if not 100 <= self.gain <= 2000:
            raise DriverError(f"servo gain must be in [100, 2000], got {self.gain}")
        if not self.period > 0:
            raise DriverError(f"servo period must be positive, got {self.period}")


@dataclass(frozen=True)
class RobotState:
    """One sample of the arm. Positions in rad, TCP pose as a 4x4 in the UR base frame."""

    timestamp: (
        float  # s, the driver's `now()` at the read (host clock on hardware, sim time in sim)
    )
    q: np.ndarray
    qd: np.ndarray
    tcp_pose: np.ndarray
    gripper_closed: bool = False
    # Told to close and not done yet: the fingers still travel (not yet stopped on an object or
    # shut). A gripper that reports nothing counts as closing for its rated closing time.
    gripper_closing: bool = False
    protective_stop: bool = False
    emergency_stop: bool = False
    program_running: bool = True  # the controller is executing our servo commands
    fault: str | None = None  # any other controller state that forbids motion, in words
    # The external force on the tool (N, base frame: what the environment pushes it with; a
    # tool pressing down on the table reads +z), as RTDE's actual_TCP_force; None if unknown.
    tcp_force: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def tcp_position(self) -> np.ndarray:
        return self.tcp_pose[:3, 3]

    @property
    def stopped(self) -> bool:
        stops = self.protective_stop or self.emergency_stop or self.fault is not None
        return stops or not self.program_running


@runtime_checkable
class RobotDriver(Protocol):
    """connect → move_home? → (read_state, servo_joint | idle)* → stop → disconnect.

    Also a context manager: leaving it (normally or on an exception) stops and disconnects."""

    settings: ServoSettings

    def connect(self) -> None: ...

    def now(self) -> float:
        """The clock states are stamped with and trajectories are sampled by (s)."""
        ...

    def read_state(self) -> RobotState: ...

    def servo_joint(self, q: np.ndarray) -> None:
        """Stream one joint target; returns after one control period."""
        ...

    def idle(self) -> None:
        """One control period without a new target (the controller holds the last one)."""
        ...

    def move_home(self, q_home: np.ndarray) -> None:
        """A planned (not streamed) move to q_home; blocks until there."""
        ...

    def set_gripper(self, closed: bool) -> None: ...

    def stop(self) -> None:
        """Leave servo mode and decelerate to rest; safe to call more than once."""
        ...

    def disconnect(self) -> None: ...

    def __enter__(self) -> RobotDriver: ...

    def __exit__(self, *exc: object) -> None: ...


def check_joint_target(q: np.ndarray) -> np.ndarray:
    """A finite 6-vector, or DriverError: drivers never forward a malformed command."""
    q = np.asarray(q, dtype=float)
    if q.shape != (6,):
        raise DriverError(f"joint target must have 6 values, got shape {q.shape}")
    if not np.isfinite(q).all():
        raise DriverError(f"joint target is not finite: {q}")
    return q
