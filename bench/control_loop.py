"""Control-loop cost and tracking of the UR5e stack on the simulated arm.

Prints one JSON line:
- servo_path p50/p99/max (ms): per-cycle compute of the 500 Hz path (ruckig sample + safety layer);
- ik p50/p99/max (ms): one IK step (rate-limited target, mink QP with daqp, ruckig re-plan);
- tcp_error_at_rest_mm / tcp_error_moving_max_mm: |TCP of the command sent - measured TCP| at
  rest and during a straight move at --speed (0.1 m/s by default), through the full stack;
- realtime: the same stack paced to the wall clock for --realtime-s seconds: cycle lateness
  p50/p99/max (ms) and the fraction of cycles more than one period late.
Issue targets: servo_path p99 < 1 ms, IK p99 < 2 ms, tracking < 2 mm at rest and < 1 cm moving.

Usage: python bench/control_loop.py [--speed 0.1] [--distance 0.25] [--realtime-s 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from ecd_robot.config import code_commit
from ecd_robot.control.check import tracking_run
from ecd_robot.control.control import ControlStack
from ecd_robot.control.safety import SafetyLayer
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver


def realtime_lateness(seconds: float) -> dict:
    """Run the stack paced to the wall clock; how late does each cycle start?"""
    driver = MujocoUR5eDriver(realtime=True)
    driver.connect()
    stack = ControlStack(driver, SafetyLayer())
    start = stack.start().tcp_position.copy()
    period = driver.settings.period
    lateness = []
    wall0 = time.monotonic()
    while driver.now() < seconds:
        offset = 0.05 * np.sin(2 * np.pi * driver.now() / 4.0)
        stack.set_goal(start + np.array([offset, 0.0, 0.0]))
        lateness.append(max(0.0, (time.monotonic() - wall0) - driver.now()))
        stack.cycle()
    ms = 1000 * np.array(lateness)
    return {
        "seconds": seconds,
        "lateness_p50_ms": float(np.median(ms)),
        "lateness_p99_ms": float(np.percentile(ms, 99)),
        "lateness_max_ms": float(ms.max()),
        "late_fraction": float((ms > 1000 * period).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speed", type=float, default=0.1)
    parser.add_argument("--distance", type=float, default=0.25)  # stays inside the box
    parser.add_argument("--realtime-s", type=float, default=5.0)
    args = parser.parse_args()
    run = tracking_run(speed=args.speed, distance=args.distance)
    commit = code_commit()
    print(
        json.dumps(
            {
                "bench": "control_loop",
                "commit": commit,
                "machine": f"{platform.machine()} {os.cpu_count()} cpus",
                **run,
                "realtime": realtime_lateness(args.realtime_s),
            }
        )
    )


if __name__ == "__main__":
    main()
