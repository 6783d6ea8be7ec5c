"""Marker corners fitted to the markers' edges (`perception/edges.py`): against the truth of
synthetic images and of the simulator's own projection, and what they refuse."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np
import pytest

from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.edges import refine_quads
from ecd_robot.sim.camera import SimCamera, sim_camera_truth, sim_marker_corners
from ecd_robot.sim.scenes import build_scene, place
from ecd_robot.world.markers import dictionary
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, TASKS, sample_task_state, task_scene

SUPERSAMPLE = 8


def synthetic_marker(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A grey 640x480 image of marker 3 (16-50 px a side, any rotation, some perspective),
    drawn at 8x and area-averaged like a camera's pixels, and its true corners (pixel centres
    at whole numbers), in detection order."""
    cell = 100
    plate = np.full((8 * cell, 8 * cell), 255, np.uint8)
    plate[cell : 7 * cell, cell : 7 * cell] = cv2.aruco.generateImageMarker(
        dictionary(), 3, 6 * cell
    )
    side, angle = rng.uniform(16, 50), rng.uniform(0, np.pi / 2)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * side / 2
    truth = square @ rotation.T + rng.uniform(200, 400, 2) + rng.normal(0, 0.08, (4, 2)) * side
    edges_in_plate = np.array([[cell, cell], [7 * cell, cell], [7 * cell, 7 * cell],
                               [cell, 7 * cell]], np.float32) - 0.5  # fmt: skip
    warp = cv2.getPerspectiveTransform(
        edges_in_plate, ((truth + 0.5) * SUPERSAMPLE - 0.5).astype(np.float32)
    )
    fine = cv2.warpPerspective(plate, warp, (640 * SUPERSAMPLE, 480 * SUPERSAMPLE), borderValue=150)
    return cv2.resize(fine, (640, 480), interpolation=cv2.INTER_AREA), truth


def coarse_quad(detector: MarkerDetector, gray: np.ndarray, marker_id: int) -> np.ndarray:
    corners, ids, _ = detector.coarse.detectMarkers(gray)
    assert ids is not None and marker_id in ids.ravel()
    return corners[list(ids.ravel()).index(marker_id)].reshape(4, 2)


def test_edge_fit_finds_synthetic_markers_corners_within_a_tenth_of_a_pixel():
    rng = np.random.default_rng(0)
    detector = MarkerDetector({3: 0.03})
    errors, coarse_errors = [], []
    for _ in range(20):
        gray, truth = synthetic_marker(rng)
        quad = coarse_quad(detector, gray, 3)
        refined, confirmed = refine_quads(gray, quad[None])
        assert confirmed[0]
        errors.append(np.abs(refined[0] - truth).max())
        coarse_errors.append(np.abs(quad - truth).max())
    assert max(errors) < 0.1, errors
    assert np.median(coarse_errors) > 0.5  # the coarse corners were a pixel off; not a no-op


@pytest.mark.parametrize("task", sorted(TASKS))
def test_detected_corners_match_the_simulators_projection(task):
    """Every marker the coarse pass sees is confirmed, its corners within 0.15 px of where the
    true camera model projects them. This also pins the true model's principal point: at
    (w / 2, h / 2) instead of ((w - 1) / 2, (h - 1) / 2) every corner was half a pixel off."""
    scene, model = task_scene(task), build_scene(task)
    data = mujoco.MjData(model)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    detector = MarkerDetector(scene.marker_sides(), scene.marker_normals())
    try:
        for seed in range(3):
            mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
            place(model, data, scene, sample_task_state(scene, np.random.default_rng(seed)))
            mujoco.mj_forward(model, data)
            truth = sim_marker_corners(
                model, data, sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH,
                                              IMAGE_HEIGHT)
            )  # fmt: skip
            gray = cv2.cvtColor(camera.render(data), cv2.COLOR_RGB2GRAY)
            _, ids, _ = detector.coarse.detectMarkers(gray)
            seen = {int(i) for i in ids.ravel()} & set(scene.marker_sides())
            found = detector._refined_corners(gray)
            assert set(found) == seen
            for marker_id, corners in found.items():
                assert np.abs(corners - truth[marker_id]).max() < 0.15, (seed, marker_id)
    finally:
        camera.close()


def test_a_hidden_side_keeps_its_coarse_line_two_refuse_the_marker_and_a_nick_is_ignored():
    rng = np.random.default_rng(3)
    detector = MarkerDetector({3: 0.03})
    gray, truth = synthetic_marker(rng)
    while np.linalg.norm(truth[1] - truth[0]) < 35:  # a marker big enough to nick one side
        gray, truth = synthetic_marker(rng)
    quad = coarse_quad(detector, gray, 3)

    def covered(image: np.ndarray, side: int, start: float, stop: float) -> np.ndarray:
        """`image` with a dark band over the quiet zone of `side` (from corner `side` to the
        next), from `start` to `stop` of its length: a finger or a post in front of it."""
        image = image.copy()
        a, b = truth[side], truth[(side + 1) % 4]
        a, b = a + start * (b - a), a + stop * (b - a)
        outward = truth[side] - truth[(side + 3) % 4]
        outward = 4.0 * outward / np.linalg.norm(outward)
        band = np.array([a - 0.2 * outward, b - 0.2 * outward, b + outward, a + outward])
        cv2.fillConvexPoly(image, np.round(band * 16).astype(np.int32), 40, cv2.LINE_AA, 4)
        return image

    # The whole of one side hidden (a post beside the goal marker): the marker is kept, that
    # side where the coarse pass put it, the rest refined.
    refined, confirmed = refine_quads(covered(gray, 0, -0.2, 1.2), quad[None])
    assert confirmed[0]
    error = np.abs(refined[0] - truth).max(axis=1)
    assert error.max() < np.abs(quad - truth).max() + 0.5
    assert error[2:].max() < 0.15  # the corners away from it are still exact
    # Two sides hidden: too little of the marker is left to confirm it.
    two = covered(covered(gray, 0, -0.2, 1.2), 1, -0.2, 1.2)
    assert not refine_quads(two, quad[None])[1][0]
    # A nick in one side (a third of it) is dropped by the line fit.
    refined, confirmed = refine_quads(covered(gray, 0, 0.4, 0.6), quad[None])
    assert confirmed[0]
    assert np.abs(refined[0] - truth).max() < 0.15


def test_no_quads_gives_no_corners():
    refined, confirmed = refine_quads(np.zeros((48, 64), np.uint8), np.zeros((0, 4, 2)))
    assert refined.shape == (0, 4, 2) and confirmed.shape == (0,)
