"""What recording costs the control loop (issue 6: <= 5% at 500 Hz state + 30 Hz images).

The UR5e stack on the simulated arm, paced to the wall clock at 500 Hz as on the real arm, runs
the same back-and-forth TCP motion for --seconds, alternately without and with an
`EpisodeRecorder` taking the joint state (and the command sent) every 2 ms cycle and a 640x480
camera frame every 1/30 s. Frames are rendered once beforehand: rendering is the camera's cost,
not the recorder's. Measured per run: the loop thread's own CPU time per cycle (time.thread_time,
so neither the pacing sleep nor the recorder's thread counts) and how late cycles start (which
is where the recorder's thread would show, through the GIL). The overhead is the extra loop CPU
per cycle as a share of the 2 ms period. Prints one JSON line (medians over --repeats).

Usage: python bench/recording.py [--seconds 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from ecd_robot.config import code_commit
from ecd_robot.control.control import ControlStack
from ecd_robot.control.safety import SafetyLayer
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.recording.writer import EpisodeRecorder
from ecd_robot.sim.scenes import build_scene
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH


def one_run(seconds: float, frame: np.ndarray, recorder: EpisodeRecorder | None) -> dict:
    """Loop-thread CPU ms per cycle, and cycle-start lateness, over `seconds` at 500 Hz."""
    driver = MujocoUR5eDriver(realtime=True)
    driver.connect()
    stack = ControlStack(driver, SafetyLayer())
    home = stack.start().tcp_position.copy()
    period = driver.settings.period
    cycles = round(seconds / period)
    every_frame = round(1 / (30 * period))
    lateness = []
    cpu_start, wall_start, robot_start = time.thread_time(), time.monotonic(), driver.now()
    for i in range(cycles):
        lateness.append((time.monotonic() - wall_start) - (driver.now() - robot_start))
        if i % 50 == 0:
            stack.set_goal(home + np.array([0.0, 0.08 * np.sin(i * period), 0.0]))
        state = stack.cycle()
        if recorder is not None:
            now = driver.now()
            recorder.joint_state(now, state.q, state.qd, stack.q_sent)
            if i % every_frame == 0:
                recorder.camera(now, frame, None)
    late = np.array(lateness) * 1000
    return {
        "cpu_ms_per_cycle": 1000 * (time.thread_time() - cpu_start) / cycles,
        "late_p99_ms": float(np.percentile(late, 99)),
        "late_over_one_period": float(np.mean(late > 1000 * period)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    model = build_scene("push-v3")
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, IMAGE_HEIGHT, IMAGE_WIDTH)
    renderer.update_scene(data, camera="scene_camera")
    frame = renderer.render().copy()
    renderer.close()
    plain, recorded, dropped, sizes = [], [], 0, []
    period_ms = 2.0
    with tempfile.TemporaryDirectory() as directory:
        for repeat in range(args.repeats):
            plain.append(one_run(args.seconds, frame, None))
            path = Path(directory) / f"run{repeat}.mcap"
            recorder = EpisodeRecorder(path, {})
            recorded.append(one_run(args.seconds, frame, recorder))
            stats = recorder.close()
            dropped += stats.dropped
            sizes.append(path.stat().st_size)
    commit = code_commit()

    def median(runs: list[dict], key: str) -> float:
        return round(float(np.median([r[key] for r in runs])), 4)

    cpu_plain, cpu_recorded = (
        median(plain, "cpu_ms_per_cycle"),
        median(recorded, "cpu_ms_per_cycle"),
    )
    print(json.dumps({
        "bench": "recording", "commit": commit, "seconds": args.seconds,
        "repeats": args.repeats, "rates": "500 Hz joint states + 30 Hz 640x480 JPEG",
        "loop_cpu_ms_per_cycle_plain": cpu_plain, "loop_cpu_ms_per_cycle_recorded": cpu_recorded,
        "overhead_share_of_period": round((cpu_recorded - cpu_plain) / period_ms, 4),
        "late_p99_ms_plain": median(plain, "late_p99_ms"),
        "late_p99_ms_recorded": median(recorded, "late_p99_ms"),
        "late_over_one_period_plain": median(plain, "late_over_one_period"),
        "late_over_one_period_recorded": median(recorded, "late_over_one_period"),
        "dropped": dropped, "mb_per_second": round(float(np.median(sizes)) / 1e6 / args.seconds, 3),
    }))  # fmt: skip


if __name__ == "__main__":
    main()
