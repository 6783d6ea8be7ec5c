"""The programs the emulator can run: a model of ur_rtde's RTDE control script.

Not built yet: `recognise` knows no program, so every script a client sends is refused (not
run) and logged. The model of ur_rtde 1.6.5's control script (servoJ, moveJ, the watchdog,
driven through the RTDE registers) comes next (issue 21).
"""

from __future__ import annotations

from ecd_robot.emulator.controller import Program


def recognise(source: str) -> Program | None:
    """The modelled program `source` is, or None (refused)."""
    return None
