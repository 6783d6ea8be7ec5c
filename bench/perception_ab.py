"""Interleaved timing of the detector with and without the small-marker upscaling, on the same
frames in one process: what the upscaling costs, as a ratio that holds on a machine whose speed
drifts (issue 22; bench/perception.py times one setting per run).

For every task, 40 scenes at the home pose; each frame is detected and folded into a fresh
observation builder (with the camera: the hammer's fit included) with UPSCALE=2 and UPSCALE=1
in turn, `--rounds` times. Prints one JSON line per task: median and p99 per setting, the
median of the per-frame ratios, and the 10 ms bound.

Usage: python bench/perception_ab.py [--scenes 40] [--rounds 3] [--busy 1]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

# bench/ is on the path when this runs as `python bench/perception_ab.py`: the sibling bench's
# load and scenes, so both time the same frames under the same load.
from perception import FRAME_BOUND_MS, busy_cores, median_p99, render_scenes, timed_frame

from ecd_robot.perception import aruco
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.sim.scenes import TASKS


def frame_ms(detector, scene, image, camera, upscale: int) -> float:
    aruco.UPSCALE = upscale
    return timed_frame(detector, scene, image, camera)[0]


def measure(task: str, scenes: int, rounds: int, busy: int) -> dict:
    scene, camera, scenes_rendered = render_scenes(task, scenes)
    frames = [image for image, _, _ in scenes_rendered]
    detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    shipped = aruco.UPSCALE
    times = {shipped: [], 1: []}
    ratios = []
    try:
        for _ in range(rounds):
            for image in frames:
                upscaled = frame_ms(detector, scene, image, camera, shipped)
                native = frame_ms(detector, scene, image, camera, 1)
                times[shipped].append(upscaled)
                times[1].append(native)
                ratios.append(upscaled / native)
    finally:
        aruco.UPSCALE = shipped

    return {
        "bench": "perception_ab", "task": task, "scenes": scenes, "rounds": rounds,
        "busy_cores": busy, "upscaled_ms": median_p99(times[shipped]),
        "native_ms": median_p99(times[1]),
        "ratio_median": round(float(np.median(ratios)), 3), "frame_bound_ms": FRAME_BOUND_MS,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--busy", type=int, default=0, help="other cores to keep busy")
    args = parser.parse_args()
    with busy_cores(args.busy):
        for task in sorted(TASKS):
            print(json.dumps(measure(task, args.scenes, args.rounds, args.busy)), flush=True)


if __name__ == "__main__":
    main()
