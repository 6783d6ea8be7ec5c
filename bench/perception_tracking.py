"""Per-frame perception cost of the deployment loop's tracking detector against a whole-frame
search on every frame, on the frames of real episodes, in one process (issue 22).

For every task, `--episodes` episodes of Meta-World's scripted expert run through the simulated
UR5e pipeline (`ecd eval --robot ur5e-sim`'s path, the rig's calibration) and every frame the
loop saw is kept. Then each episode's frames are replayed in order, each frame timed with both
detectors in turn (interleaved, so the ratio holds on a machine whose speed drifts), each with
its own observation builder: detection + pose + observation, as the loop times it.

One JSON line per task: median and p99 per frame of each path, the median per-frame ratio, the
10 ms bound and whether the tracker's p99 keeps it; how often the two disagree (a marker one
found and the other did not) and the largest corner difference where both found a marker; the
tallest marker in pixels (the band overlap must exceed it) and the whole-frame searches the
tracker made.

Usage: python bench/perception_tracking.py [--episodes 3] [--seed 7000] [--busy 1]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

# bench/ is on the path when this runs as `python bench/perception_tracking.py`.
from perception import FRAME_BOUND_MS, busy_cores

from ecd_robot.deploy import SimDeployment, calibrated_camera, scripted_policy
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.perception.tracking import MarkerTracker
from ecd_robot.sim.scenes import TASKS, task_scene


def episode_frames(task: str, seeds: list[int]) -> tuple[list[list[np.ndarray]], object]:
    """The frames each episode's loop detected on, in order, and the camera model it used."""
    camera = calibrated_camera(task)
    deployment = SimDeployment(task, scripted_policy(task), calibration=camera)
    detect, frames = deployment.detector.detect, []

    def keep(image, cam):
        frames[-1].append(image.copy())
        return detect(image, cam)

    deployment.detector.detect = keep
    try:
        for seed in seeds:
            frames.append([])
            deployment.run_episode(seed)
    finally:
        deployment.close()
    return frames, camera


def timed(detect, builder: ObservationBuilder, image, camera, now: float):
    started = time.perf_counter()
    found = detect(image, camera)
    builder.update(found, now, camera)
    return 1000 * (time.perf_counter() - started), found


def side_px(corners: np.ndarray) -> float:
    return float(np.ptp(corners[:, 1]))


def measure(task: str, frames: list[list[np.ndarray]], camera) -> dict:
    scene = task_scene(task)
    detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    tracker = MarkerTracker(MarkerDetector(scene.marker_sides(), scene.marker_normals()))
    whole_ms, tracked_ms, ratios = [], [], []
    disagreements, corner_diff, tallest, full_searches = 0, 0.0, 0.0, 0
    for sequence in frames:
        tracker.reset()
        whole_builder, tracked_builder = ObservationBuilder(scene), ObservationBuilder(scene)
        for step, image in enumerate(sequence):
            now = step / 10.0
            whole_t, whole = timed(detector.detect, whole_builder, image, camera, now)
            tracked_t, tracked = timed(tracker.detect, tracked_builder, image, camera, now)
            whole_ms.append(whole_t)
            tracked_ms.append(tracked_t)
            ratios.append(tracked_t / whole_t)
            disagreements += len(set(whole) ^ set(tracked))
            for marker_id in set(whole) & set(tracked):
                diff = np.abs(whole[marker_id].corners - tracked[marker_id].corners).max()
                corner_diff = max(corner_diff, float(diff))
            tallest = max([tallest] + [side_px(p.corners) for p in whole.values()])
        full_searches += tracker.full_searches

    def summary(values: list[float]) -> dict[str, float]:
        return {"median": round(float(np.median(values)), 2),
                "p99": round(float(np.percentile(values, 99)), 2)}  # fmt: skip

    return {
        "bench": "perception_tracking", "task": task, "episodes": len(frames),
        "frames": len(whole_ms), "tracked_ms": summary(tracked_ms),
        "whole_frame_ms": summary(whole_ms), "ratio_median": round(float(np.median(ratios)), 3),
        "frame_bound_ms": FRAME_BOUND_MS,
        "tracked_p99_within_bound": bool(np.percentile(tracked_ms, 99) <= FRAME_BOUND_MS),
        "markers_found_by_one_only": disagreements, "max_corner_diff_px": round(corner_diff, 3),
        "tallest_marker_px": round(tallest, 1), "band_overlap_px": tracker.overlap,
        "whole_frame_searches": full_searches,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=7000)
    parser.add_argument("--busy", type=int, default=0, help="other cores to keep busy")
    args = parser.parse_args()
    seeds = list(range(args.seed, args.seed + args.episodes))
    for task in sorted(TASKS):
        frames, camera = episode_frames(task, seeds)  # rendered without the load
        with busy_cores(args.busy):
            row = measure(task, frames, camera)
        print(json.dumps(row | {"seeds": seeds, "busy_cores": args.busy}), flush=True)


if __name__ == "__main__":
    main()
