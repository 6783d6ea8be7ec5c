"""ArUco perception against simulator ground truth (issue 5: median object error <= 5 mm, and
perception + observation building <= 10 ms per 640x480 frame).

Prints one JSON line per task and camera model (the simulated camera's truth, and the saved
calibration): median / p90 / max object-centre and goal errors over fresh random scenes, the
share of scenes with everything seen, and per-frame time of detection + pose + observation.

Usage: python bench/perception.py [--scenes 40] [--busy 1]   (each task's rig calibration,
`CameraRig.calibration_path`). `--busy N` keeps N other cores busy (a spinning process each)
while it measures, as a deployment shares the machine with the policy, recording and the
viewer; each row states the per-frame bound (`frame_bound_ms`, the 10 Hz loop's 10 ms
perception budget) and whether its p99 keeps it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import time
from collections.abc import Iterator

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np

from ecd_robot.deploy.sim import calibrated_camera
from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.sim.camera import SimCamera, sim_camera_truth
from ecd_robot.sim.scenes import build_scene, object_position_mw, place
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, TASKS, sample_task_state, task_scene

FRAME_BOUND_MS = 10.0  # perception + observation per frame, within the 10 Hz loop's 100 ms


def spin() -> None:
    """Burn one core until terminated (the load beside the measurement)."""
    while True:
        pass


@contextlib.contextmanager
def busy_cores(count: int) -> Iterator[None]:
    """`count` spinning processes for the duration: other cores kept busy."""
    spinners = [multiprocessing.Process(target=spin, daemon=True) for _ in range(count)]
    for process in spinners:
        process.start()
    try:
        yield
    finally:
        for process in spinners:
            process.terminate()


def render_scenes(task: str, scenes: int):
    """The task's scene, its camera's true model, and `scenes` random scenes at the home pose:
    (image, object position, goal) each, seeds 0..scenes-1."""
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    frames = []
    for seed in range(scenes):
        mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
        state = sample_task_state(scene, np.random.default_rng(seed))
        place(model, data, scene, state)
        frames.append((camera.render(data), object_position_mw(model, data, scene), state.goal))
    camera.close()
    truth = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    return scene, truth, frames


def timed_frame(detector: MarkerDetector, scene, image, camera) -> tuple[float, dict]:
    """One frame as the loop times it: detection, pose and a fresh builder's update with the
    camera (the hammer's fit included). Returns (ms, the detections)."""
    started = time.perf_counter()
    found = detector.detect(image, camera)
    ObservationBuilder(scene).update(found, 0.0, camera)
    return 1000 * (time.perf_counter() - started), found


def median_p99(values: list[float]) -> dict[str, float]:
    return {"median": round(float(np.median(values)), 2),
            "p99": round(float(np.percentile(values, 99)), 2)}  # fmt: skip


def millimetres(errors: list[float]) -> dict[str, float]:
    values = 1000 * np.asarray(errors)
    return {
        "median": round(float(np.median(values)), 2),
        "p90": round(float(np.percentile(values, 90)), 2),
        "max": round(float(values.max()), 2),
    }


def measure(task: str, scenes: int, busy: int = 0) -> list[dict]:
    scene, truth, frames = render_scenes(task, scenes)
    detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    rows = []
    for name, cam in (("ground_truth", truth), ("calibrated", calibrated_camera(task))):
        obj_err, goal_err, times, complete = [], [], [], 0
        for image, obj, goal in frames:
            builder = ObservationBuilder(scene)
            t = time.perf_counter()
            builder.update(detector.detect(image, cam), now=0.0, camera=cam)
            if builder.status(0.0)[0] == "stop":
                times.append(time.perf_counter() - t)
                continue
            obs = builder.observation(np.zeros(3))
            times.append(time.perf_counter() - t)
            complete += 1
            obj_err.append(np.linalg.norm(obs[3:6] - obj))
            goal_err.append(
                np.linalg.norm(obs[9:11] - goal[:2])
            )  # the goal marker lies on the table
        ms = 1000 * np.array(times)
        rows.append(
            {
                "bench": "perception", "task": task, "camera": name, "scenes": scenes,
                "all_seen": complete / scenes, "object_error_mm": millimetres(obj_err),
                "goal_error_mm": millimetres(goal_err),
                "frame_ms": {"median": round(float(np.median(ms)), 2),
                             "p99": round(float(np.percentile(ms, 99)), 2)},
                "frame_bound_ms": FRAME_BOUND_MS,
                "p99_within_bound": bool(np.percentile(ms, 99) <= FRAME_BOUND_MS),
                "busy_cores": busy,
            }
        )  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=40)
    parser.add_argument("--busy", type=int, default=0, help="other cores to keep busy")
    args = parser.parse_args()
    with busy_cores(args.busy):
        for task in sorted(TASKS):
            for row in measure(task, args.scenes, args.busy):
                print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
