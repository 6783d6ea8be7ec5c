"""Camera calibration in simulation: ChArUco intrinsics and eye-to-hand extrinsics within the
bounds against the true camera; saved files that are missing, foreign, stale or corrupt."""

import numpy as np
import pytest
import yaml

from ecd_robot.deploy.sim_calibration import simulated_views
from ecd_robot.errors import ConfigError
from ecd_robot.perception.calibration import calibrate_from_views, extrinsic_error, load_calibration
from ecd_robot.world.tasks import IMAGE_HEIGHT, IMAGE_WIDTH, task_scene

SIZE = (IMAGE_WIDTH, IMAGE_HEIGHT)
RIG = task_scene("push-v3").camera.describe()


@pytest.fixture(scope="module")
def calibrated():
    views, truth = simulated_views("push-v3", count=25, seed=0)
    return calibrate_from_views(views, "scene_camera", RIG), truth


def test_calibration_in_simulation_is_within_the_bounds(calibrated):
    result, truth = calibrated
    assert result.views_used >= 10
    assert result.reprojection_rms_px < 0.5
    position, rotation = extrinsic_error(result.camera, truth)
    assert position < 0.005 and rotation < 0.5
    np.testing.assert_allclose(result.camera.K[:2, :2], truth.K[:2, :2], rtol=0.01)


def test_saved_calibration_round_trips_and_bad_files_are_refused(calibrated, tmp_path):
    result, _ = calibrated
    path = tmp_path / "cam.yaml"
    result.save(path)
    loaded = load_calibration(path, "scene_camera", SIZE, RIG)
    np.testing.assert_allclose(loaded.camera.T_base_cam, result.camera.T_base_cam)
    with pytest.raises(ConfigError, match="no camera calibration"):
        load_calibration(tmp_path / "missing.yaml", "scene_camera", SIZE)
    with pytest.raises(ConfigError, match="not 'wrist_camera'"):
        load_calibration(path, "wrist_camera", SIZE)
    with pytest.raises(ConfigError, match="stale"):
        load_calibration(path, "scene_camera", SIZE, rig="moved 10 cm")
    data = yaml.safe_load(path.read_text())
    del data["K"]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="not a valid calibration"):
        load_calibration(path, "scene_camera", SIZE)
    path.write_text("{{{ not yaml")
    with pytest.raises(ConfigError, match="not a valid calibration"):
        load_calibration(path, "scene_camera", SIZE)


def test_too_few_views_is_a_clear_error():
    views, _ = simulated_views("push-v3", count=3, seed=1)
    with pytest.raises(ConfigError, match="need at least 6"):
        calibrate_from_views(views, "scene_camera")
