"""The deployment loop's marker tracker on rendered frames: the whole-frame search's answers at
a fraction of its search, and a marker that went away found again within the band cycle."""

import mujoco
import numpy as np
import pytest

from ecd_robot.perception.aruco import MarkerDetector
from ecd_robot.perception.camera import SimCamera, sim_camera_truth
from ecd_robot.perception.tracking import MarkerTracker, band_rows, search_window
from ecd_robot.sim.scenes import (
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    TaskState,
    build_scene,
    place,
    sample_task_state,
    task_scene,
)

TASK = "push-v3"


@pytest.fixture(scope="module")
def rig():
    scene, model = task_scene(TASK), build_scene(TASK)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    camera = SimCamera(model, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    truth = sim_camera_truth(model, data, "scene_camera", IMAGE_WIDTH, IMAGE_HEIGHT)
    start = sample_task_state(scene, np.random.default_rng(3))

    def frame(obj_xy) -> np.ndarray:
        obj = start.obj.copy()
        obj[:2] = obj_xy
        place(model, data, scene, TaskState(obj, start.goal))
        return camera.render(data)

    yield scene, truth, start, frame
    camera.close()


def detectors(scene) -> tuple[MarkerDetector, MarkerTracker]:
    def make() -> MarkerDetector:
        return MarkerDetector(scene.marker_sides(), scene.marker_normals())

    return make(), MarkerTracker(make())


def test_a_moving_puck_gets_the_whole_frame_searchs_corners_with_one_whole_search(rig):
    scene, camera, start, frame = rig
    whole, tracker = detectors(scene)
    # The puck slides 1 cm per frame, faster than any pushing the policy does at 10 Hz.
    path = [start.obj[:2] + [0.01 * i, 0.004 * i] for i in range(12)]
    for xy in path:
        image = frame(xy)
        expected, tracked = whole.detect(image, camera), tracker.detect(image, camera)
        assert set(tracked) == set(expected) == set(scene.marker_sides())
        for marker_id, pose in expected.items():
            np.testing.assert_allclose(tracked[marker_id].corners, pose.corners, atol=1e-9)
            np.testing.assert_allclose(tracked[marker_id].T_base_marker, pose.T_base_marker)
    assert tracker.full_searches == 1  # the first frame only


def test_a_marker_that_went_away_is_found_again_within_the_band_cycle(rig):
    scene, camera, start, frame = rig
    whole, tracker = detectors(scene)
    assert set(tracker.detect(frame(start.obj[:2]), camera)) == set(scene.marker_sides())
    for _ in range(4):  # the puck out of the camera's view: only the goal is tracked
        away = tracker.detect(frame([5.0, 5.0]), camera)
        assert set(away) == set(whole.detect(frame([5.0, 5.0]), camera))
    # Back, 10 cm from where it left: far outside the window its old track would search.
    back = start.obj[:2] + [-0.10, 0.0]
    image = frame(back)
    puck = set(whole.detect(image, camera)) - set(away)
    assert puck, "the puck's markers are in view again"
    frames_to_find = next(
        i for i in range(1, tracker.bands + 1) if puck <= set(tracker.detect(image, camera))
    )
    assert frames_to_find <= tracker.bands
    assert tracker.full_searches == 1  # found by the bands, never by a whole-frame search
    tracker.reset()  # a new episode starts with a whole-frame search
    assert set(tracker.detect(image, camera)) == set(scene.marker_sides())
    assert tracker.full_searches == 1


def test_bands_cover_every_row_and_hold_any_marker_up_to_the_overlap():
    rows = band_rows(480, 4, 80)
    assert rows[0][0] == 0 and rows[-1][1] == 480
    for top in range(0, 480 - 80):  # a marker 80 rows tall starting at any row
        assert any(start <= top and top + 80 <= stop for start, stop in rows)


def test_a_marker_predicted_out_of_the_frame_has_no_window():
    quad = np.array([[700.0, 10], [730, 10], [730, 40], [700, 40]])
    assert search_window(quad, (480, 640)) is None
    inside = search_window(quad - [400, 0], (480, 640))
    assert inside is not None and inside[0] >= 0 and inside[2] <= 640


def test_bad_band_settings_are_refused():
    with pytest.raises(ValueError, match="bands"):
        MarkerTracker(MarkerDetector({0: 0.04}), bands=0)
