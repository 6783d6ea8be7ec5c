"""Marker corners fitted to their edges (what ships, `perception/edges.py`) against the AprilTag
refinement they replaced (OpenCV's CORNER_REFINE_APRILTAG in a crop around each coarse marker,
crops of markers under 30 px resized twice), in one process on the same frames (issue 22).

Accuracy: for every task, `--scenes` random scenes at the home pose, each marker's corners
against where the simulator's true camera projects them (`sim_marker_corners`): the largest
coordinate error per marker (median / p90 / max over markers, px), the mean signed offset, and
markers confirmed of those the coarse pass saw.

Cost: the frames of `--episodes` scripted episodes per task through the simulated UR5e pipeline
(the arm in view, objects moving), each timed with both refinements in turn (`--rounds` times,
so the ratio holds on a machine whose speed drifts): detection + pose + observation, as the
loop times a frame, with `--busy` other cores kept busy. Median and p99 of each, the median
per-frame ratio, and the 10 ms bound.

Usage: python bench/corner_refinement.py [--scenes 20] [--episodes 1] [--rounds 3] [--busy 1]
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import mujoco
import numpy as np

# bench/ is on the path when this runs as `python bench/corner_refinement.py`.
from perception import FRAME_BOUND_MS, busy_cores, median_p99, timed_frame
from perception_episodes import episode_frames

from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.sim.camera import SimCamera, sim_camera_truth, sim_marker_corners
from ecd_robot.sim.scenes import build_scene, place
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, TASKS, sample_task_state, task_scene

SMALL_MARKER_PX, UPSCALE = 30.0, 2  # the AprilTag path's settings, as they shipped


class AprilTagCrops(MarkerDetector):
    """The detector as it was before the edge fit: AprilTag refinement in a crop around each
    coarse marker (padded by 0.6 of its size, 1.8 where that fails; small markers resized
    twice, with half the padding)."""

    def __init__(self, sides, normals=None) -> None:
        super().__init__(sides, normals)
        params = cv2.aruco.DetectorParameters()
        params.perspectiveRemovePixelPerCell = 8
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_APRILTAG
        self.apriltag = cv2.aruco.ArucoDetector(self.coarse.getDictionary(), params)

    def _refined_corners(self, gray: np.ndarray) -> dict[int, np.ndarray]:
        corners, ids, _ = self.coarse.detectMarkers(gray)
        refined: dict[int, np.ndarray] = {}
        if ids is None:
            return refined
        for quad, marker_id in zip(corners, ids.ravel(), strict=True):
            if int(marker_id) not in self.sides:
                continue
            quad = quad.reshape(4, 2)
            side_px = float(np.linalg.norm(np.roll(quad, 1, axis=0) - quad, axis=1).min())
            scales = (UPSCALE,) if side_px < SMALL_MARKER_PX else (1, UPSCALE)
            for scale in scales:
                for pad in (0.6, 1.8):
                    fine = self._in_crop(gray, quad, int(marker_id), pad / scale, scale)
                    if fine is not None:
                        refined[int(marker_id)] = fine
                        break
                if int(marker_id) in refined:
                    break
        return refined

    def _in_crop(self, gray, quad, marker_id: int, pad: float, scale: int):
        low, high = quad.min(axis=0), quad.max(axis=0)
        margin = max(8.0, pad * float((high - low).max()))
        x0, y0 = np.maximum(np.floor(low - margin).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(high + margin).astype(int), gray.shape[::-1])
        crop = np.ascontiguousarray(gray[y0:y1, x0:x1])
        if scale != 1:
            crop = cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        fine, fine_ids, _ = self.apriltag.detectMarkers(crop)
        if fine_ids is None:
            return None
        for fine_quad, fine_id in zip(fine, fine_ids.ravel(), strict=True):
            if fine_id == marker_id:
                crop_px = (fine_quad.reshape(4, 2).astype(np.float64) + 0.5) / scale - 0.5
                return crop_px + np.array([x0, y0], float)
        return None


def accuracy(task: str, scenes: int) -> dict:
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    detectors = {
        "edges": MarkerDetector(scene.marker_sides(), scene.marker_normals()),
        "apriltag": AprilTagCrops(scene.marker_sides(), scene.marker_normals()),
    }
    errors = {name: [] for name in detectors}
    offsets = {name: [] for name in detectors}
    seen = 0
    try:
        for seed in range(scenes):
            mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
            place(model, data, scene, sample_task_state(scene, np.random.default_rng(seed)))
            mujoco.mj_forward(model, data)
            truth_camera = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
            truth = sim_marker_corners(model, data, truth_camera)
            gray = cv2.cvtColor(camera.render(data), cv2.COLOR_RGB2GRAY)
            _, ids, _ = detectors["edges"].coarse.detectMarkers(gray)
            seen += len({int(i) for i in ([] if ids is None else ids.ravel())} & set(truth))
            for name, detector in detectors.items():
                for marker_id, corners in detector._refined_corners(gray).items():
                    error = corners - truth[marker_id]
                    errors[name].append(float(np.abs(error).max()))
                    offsets[name].append(error.mean(axis=0))
    finally:
        camera.close()

    def summary(name: str) -> dict:
        values = np.asarray(errors[name])
        return {"confirmed": len(values), "corner_error_px": {
            "median": round(float(np.median(values)), 3),
            "p90": round(float(np.percentile(values, 90)), 3),
            "max": round(float(values.max()), 3)},
            "mean_offset_px": np.round(np.mean(offsets[name], axis=0), 3).tolist()}  # fmt: skip

    return {"markers_seen": seen, **{name: summary(name) for name in detectors}}


def cost(task: str, episodes: int, rounds: int, busy: int) -> dict:
    frames, camera = episode_frames(task, list(range(7000, 7000 + episodes)))
    scene = task_scene(task)
    edges = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    apriltag = AprilTagCrops(scene.marker_sides(), scene.marker_normals())
    times: dict[str, list[float]] = {"edges": [], "apriltag": []}
    ratios = []
    with busy_cores(busy):
        for _ in range(rounds):
            for image in frames:
                a_ms, _ = timed_frame(edges, scene, image, camera)
                b_ms, _ = timed_frame(apriltag, scene, image, camera)
                times["edges"].append(a_ms)
                times["apriltag"].append(b_ms)
                ratios.append(a_ms / b_ms)
    return {
        "frames": len(frames), "rounds": rounds, "busy_cores": busy,
        "edges_ms": median_p99(times["edges"]), "apriltag_ms": median_p99(times["apriltag"]),
        "ratio_median": round(float(np.median(ratios)), 3), "frame_bound_ms": FRAME_BOUND_MS,
        "edges_p99_within_bound": bool(np.percentile(times["edges"], 99) <= FRAME_BOUND_MS),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--busy", type=int, default=0, help="other cores to keep busy")
    args = parser.parse_args()
    for task in sorted(TASKS):
        row = {"bench": "corner_refinement", "task": task, "scenes": args.scenes}
        row |= {"accuracy": accuracy(task, args.scenes)}
        row |= {"cost": cost(task, args.episodes, args.rounds, args.busy)}
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
