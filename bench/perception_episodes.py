"""Perception cost on the frames of real episodes (the arm in view, objects moving), the shipped
detector against a baseline setting of the coarse pass, interleaved in one process (issue 22).

For every task, `--episodes` episodes of Meta-World's scripted expert run through the simulated
UR5e pipeline (`ecd eval --robot ur5e-sim`'s path, the rig's calibration) and every frame the
loop detected on is kept. Then every frame is detected `--rounds` times with each detector in
turn (so the ratio holds on a machine whose speed drifts), each with its own observation
builder: detection + pose + observation, as the loop times it. The baseline differs only in the
coarse pass's adaptive-threshold windows (`--baseline-windows MIN,MAX,STEP`, default OpenCV's
3,23,10).

One JSON line per task: median and p99 per frame of each, the median per-frame ratio, the 10 ms
bound and whether the shipped p99 keeps it, markers found by one only and the largest corner
difference where both found a marker.

Usage: python bench/perception_episodes.py [--episodes 1] [--seed 7000] [--rounds 2] [--busy 1]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

# bench/ is on the path when this runs as `python bench/perception_episodes.py`.
from perception import FRAME_BOUND_MS, busy_cores, median_p99, timed_frame

from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.sim import SimDeployment, calibrated_camera
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.world.tasks import TASKS, task_scene


def episode_frames(task: str, seeds: list[int]) -> tuple[list[np.ndarray], object]:
    """Every frame the loop detected on over the episodes, and the camera model it used."""
    camera = calibrated_camera(task)
    deployment = SimDeployment(task, scripted_policy(task), calibration=camera)
    detect, frames = deployment.detector.detect, []

    def keep(image, cam):
        frames.append(image.copy())
        return detect(image, cam)

    deployment.detector.detect = keep
    try:
        for seed in seeds:
            deployment.run_episode(seed)
    finally:
        deployment.close()
    return frames, camera


def with_windows(scene, windows: tuple[int, int, int]) -> MarkerDetector:
    detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    params = detector.coarse.getDetectorParameters()
    params.adaptiveThreshWinSizeMin, params.adaptiveThreshWinSizeMax = windows[:2]
    params.adaptiveThreshWinSizeStep = windows[2]
    detector.coarse.setDetectorParameters(params)
    return detector


def measure(task: str, frames, camera, windows, rounds: int) -> dict:
    scene = task_scene(task)
    shipped = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    baseline = with_windows(scene, windows)
    times: dict[str, list[float]] = {"shipped": [], "baseline": []}
    ratios, one_only, corner_diff = [], 0, 0.0
    for _ in range(rounds):
        for image in frames:
            a_ms, a = timed_frame(shipped, scene, image, camera)
            b_ms, b = timed_frame(baseline, scene, image, camera)
            times["shipped"].append(a_ms)
            times["baseline"].append(b_ms)
            ratios.append(a_ms / b_ms)
            one_only += len(set(a) ^ set(b))
            for marker_id in set(a) & set(b):
                diff = float(np.abs(a[marker_id].corners - b[marker_id].corners).max())
                corner_diff = max(corner_diff, diff)

    return {
        "bench": "perception_episodes", "task": task, "frames": len(frames), "rounds": rounds,
        "shipped_ms": median_p99(times["shipped"]), "baseline_ms": median_p99(times["baseline"]),
        "baseline_windows": list(windows), "ratio_median": round(float(np.median(ratios)), 3),
        "frame_bound_ms": FRAME_BOUND_MS,
        "shipped_p99_within_bound": bool(np.percentile(times["shipped"], 99) <= FRAME_BOUND_MS),
        "markers_found_by_one_only": one_only // rounds,
        "max_corner_diff_px": round(corner_diff, 3),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--seed", type=int, default=7000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--busy", type=int, default=0, help="other cores to keep busy")
    parser.add_argument("--baseline-windows", default="3,23,10", help="MIN,MAX,STEP px")
    args = parser.parse_args()
    windows = tuple(int(v) for v in args.baseline_windows.split(","))
    seeds = list(range(args.seed, args.seed + args.episodes))
    for task in sorted(TASKS):
        frames, camera = episode_frames(task, seeds)  # rendered without the load
        with busy_cores(args.busy):
            row = measure(task, frames, camera, windows, args.rounds)
        print(json.dumps(row | {"seeds": seeds, "busy_cores": args.busy}), flush=True)


if __name__ == "__main__":
    main()
