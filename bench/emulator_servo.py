"""The servo cycle end to end through the socket: RtdeUR5eDriver.servo_joint at 500 Hz through
the real ur_rtde 1.6.5 to the UR controller emulator (its own process), and how regularly the
servoJ packages arrive there.

Prints one JSON line with, for each, the period's p50/p99/max and the jitter |period - 2 ms|
p50/p99 (ms):
- `host_pacing` (the baseline, same run): initPeriod/waitPeriod alone (the receive
  interface's), nothing sent;
- `host_cycle`: the driver's servo_joint calls as the host sees them (pacing + servoJ);
- `controller_arrival`: the intervals between servoJ packages arriving at the controller.
The socket's share is what `controller_arrival` adds to `host_cycle`. Absolute figures depend on
the machine's load; compare within one run.

Usage: python bench/emulator_servo.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver
from ecd_robot.emulator.process import EmulatorProcess
from ecd_robot.robot.kinematics import HOME_Q

PERIOD_MS = 2.0


def figures(times_s: list[float]) -> dict:
    periods = np.diff(np.asarray(times_s)) * 1000.0
    jitter = np.abs(periods - PERIOD_MS)
    return {
        "n": len(periods),
        "period_p50_ms": round(float(np.percentile(periods, 50)), 3),
        "period_p99_ms": round(float(np.percentile(periods, 99)), 3),
        "period_max_ms": round(float(periods.max()), 3),
        "jitter_p50_ms": round(float(np.percentile(jitter, 50)), 3),
        "jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    cycles = int(args.seconds / (PERIOD_MS / 1000.0))
    with EmulatorProcess() as emulator:
        import rtde_receive

        # The baseline first, on a receive interface alone: once the driver's control
        # interface has set its watchdog, a loop that sends nothing would stop the script.
        receive = rtde_receive.RTDEReceiveInterface(emulator.host)
        pacing = []
        for _ in range(cycles):
            start = receive.initPeriod()
            pacing.append(time.monotonic())
            receive.waitPeriod(start)
        receive.disconnect()
        driver = RtdeUR5eDriver(emulator.host)
        driver.connect()
        try:
            emulator.command("servo_arrivals")  # forget the connect's packages
            host = []
            q = HOME_Q.copy()
            for k in range(cycles):
                q[0] = HOME_Q[0] + 0.05 * np.sin(2 * np.pi * 0.2 * k * PERIOD_MS / 1000.0)
                host.append(time.monotonic())
                driver.servo_joint(q)
            arrivals = emulator.command("servo_arrivals", timeout=30.0)["arrivals"]
        finally:
            driver.disconnect()
    print(
        json.dumps(
            {
                "bench": "emulator_servo",
                "seconds": args.seconds,
                "host_pacing": figures(pacing),
                "host_cycle": figures(host),
                "controller_arrival": figures(arrivals),
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
