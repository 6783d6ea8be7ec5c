"""Meta-World actions to TCP goals: the policy side of the deployment pipeline.

A Meta-World action moves the hand by clip(a[:3], -1, 1) * 1 cm per step (its mocap scale); one
policy step here is one Meta-World step, so at 10 Hz a full action is 0.1 m/s. The delta is
turned from Meta-World into base coordinates (`world.frames`) and added to the current goal; the
safety layer then clips it to the workspace. a[3] drives the gripper, with hysteresis so noise
around zero does not chatter it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ecd_robot.errors import ConfigError
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M, vector_mw_to_base


@dataclass
class ActionAdapter:
    gain: float = 1.0  # multiplies the policy's action scale
    scale_m: float = METAWORLD_ACTION_SCALE_M  # metres per step at full action (the checkpoint's)
    # Meta-World's effort: positive closes; its scripted policies send 0 for "open" and 0.6-1 for
    # "grasp". Closed above 0.3, open below 0.1, unchanged in between.
    close_above: float = 0.3
    open_below: float = 0.1
    gripper_closed: bool = False

    def __call__(self, action: np.ndarray, goal_base: np.ndarray) -> np.ndarray:
        """The next TCP goal (base frame) for `action` from the current goal."""
        action = np.asarray(action, dtype=float)
        if action.shape != (4,) or not np.isfinite(action).all():
            raise ConfigError(f"policy action must be 4 finite numbers, got {action!r}")
        delta_mw = np.clip(action[:3], -1.0, 1.0) * self.scale_m * self.gain
        if action[3] > self.close_above:
            self.gripper_closed = True
        elif action[3] < self.open_below:
            self.gripper_closed = False
        return np.asarray(goal_base, float) + vector_mw_to_base(delta_mw)
