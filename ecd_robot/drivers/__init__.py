"""Robot drivers behind one contract (`RobotDriver`): the simulated UR5e and the real one."""

from ecd_robot.drivers.base import (
    DriverError,
    ProtectiveStopError,
    RobotDriver,
    RobotState,
    ServoSettings,
)

__all__ = ["DriverError", "ProtectiveStopError", "RobotDriver", "RobotState", "ServoSettings"]
