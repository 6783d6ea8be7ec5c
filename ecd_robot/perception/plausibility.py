"""The calibration checked against an episode's first frame (issue 16, class 5).

A calibration file can be plausible on its own (`calibration.implausible_camera`) and still be
wrong for today's rig: the camera bumped, the tripod moved, another rig's file. Then every
object is perceived somewhere it is not, and the arm goes there. At an episode's start the
scene is known in outline: the goal marker lies flat on a surface of known height
(`goal_marker_surface_z`), everything rests on the table (z = 0 in the base frame) inside the
workspace's footprint, upright as placed. A goal marker off its height, a marker below the
table, far outside the footprint or tilted far from its nominal normal means the camera model
does not fit the camera, and the episode stops before the first command.

Measured over 40 scenes per task with the committed calibrations: the goal marker's height
within 2.2 mm of its surface, no marker below -5 mm, tilts up to 5.3 deg (the hammer's). The
calibration turned 3 deg about the camera's x axis (the tripod tipping forward or back) moved
the goal marker 2.3-3.5 cm up or down, which the height test catches; turned about its y axis
it moved 0.5 cm, which no test here can tell from a true scene.
"""

from __future__ import annotations

import numpy as np

from ecd_robot.perception.aruco import MarkerPose
from ecd_robot.world.tasks import TaskScene
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW

GOAL_HEIGHT_TOLERANCE_M = 0.015  # the goal marker's centre against its surface's height
BELOW_TABLE_M = 0.01  # markers' centres this far below the table top: not on the table
FOOTPRINT_MARGIN_M = 0.15  # around the workspace's x-y footprint (objects lie within it)
NORMAL_TOLERANCE_DEG = 12.0  # a marker's normal against its nominal one (objects upright)


def first_frame_problems(detections: dict[int, MarkerPose], scene: TaskScene) -> list[str]:
    """What the first frame's markers say is wrong with the camera model (empty: plausible)."""
    problems = []
    normals = scene.marker_normals()
    goal = detections.get(scene.goal_marker_id)
    if goal is not None:
        height = float(goal.T_base_marker[2, 3])
        off = height - scene.goal_marker_surface_z
        if abs(off) > GOAL_HEIGHT_TOLERANCE_M:
            problems.append(
                f"the goal marker is {100 * abs(off):.1f} cm {'above' if off > 0 else 'below'} "
                f"the surface it lies on (seen at z {height:.3f} m)"
            )
    low = np.array(WORKSPACE_LOW[:2]) - FOOTPRINT_MARGIN_M
    high = np.array(WORKSPACE_HIGH[:2]) + FOOTPRINT_MARGIN_M
    for marker_id, pose in sorted(detections.items()):
        centre = pose.T_base_marker[:3, 3]
        where = f"marker {marker_id} at {np.round(centre, 3).tolist()} m"
        if centre[2] < -BELOW_TABLE_M:
            problems.append(f"{where} is {100 * -centre[2]:.0f} cm below the table")
        elif (centre[:2] < low).any() or (centre[:2] > high).any():
            problems.append(f"{where} is outside the workspace's footprint")
        nominal = normals.get(marker_id)  # upright as placed
        if nominal is not None:
            cosine = float(np.clip(pose.T_base_marker[:3, 2] @ nominal, -1.0, 1.0))
            tilt = float(np.degrees(np.arccos(cosine)))
            if tilt > NORMAL_TOLERANCE_DEG:
                problems.append(f"{where} is tilted {tilt:.0f} deg from upright")
    return problems
