"""Printable markers: each sheet holds the right marker at its true printed size."""

import cv2
import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.world.marker_sheet import MM_PER_INCH, write_marker_sheets
from ecd_robot.world.markers import dictionary
from ecd_robot.world.tasks import TASKS, task_scene


@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_marker_of_a_scene_prints_detectable_at_its_true_size(task, tmp_path):
    printed = write_marker_sheets(task, tmp_path, dpi=300)
    assert {p.marker_id for p in printed} == set(task_scene(task).marker_sides())
    detector = cv2.aruco.ArucoDetector(dictionary(), cv2.aruco.DetectorParameters())
    for sheet in printed:
        image = Image.open(sheet.path)
        dpi = image.info["dpi"][0]
        corners, ids, _ = detector.detectMarkers(np.array(image.convert("L")))
        assert ids is not None and ids.ravel().tolist() == [sheet.marker_id]
        side_px = np.linalg.norm(corners[0][0][0] - corners[0][0][1])
        # The detector's corner estimate sits within a pixel or so of the square's true edge.
        assert side_px / dpi * MM_PER_INCH == pytest.approx(sheet.square_mm, abs=0.3)
        assert sheet.square_mm == pytest.approx(
            1000 * task_scene(task).marker_sides()[sheet.marker_id]
        )
    assert (tmp_path / "markers.md").read_text().count("| ") >= len(printed)


def test_markers_cli_writes_sheets_and_refuses_unknown_tasks(tmp_path):
    runner = CliRunner()
    done = runner.invoke(app, ["markers", "--task", "shelf-place-v3", "--out", str(tmp_path)])
    assert done.exit_code == 0, done.output
    assert len(list(tmp_path.glob("*.png"))) == 3
    refused = runner.invoke(app, ["markers", "--task", "reach-v3", "--out", str(tmp_path)])
    assert refused.exit_code == 1 and "push-v3" in refused.output
