"""A task scene around the emulated arm: the world beyond the controller that a real cell has
(table, objects, goal) and that only the harness may look at directly (ground truth)."""

from __future__ import annotations

import numpy as np

from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.sim.scenes import build_scene, object_position_mw, place, task_success
from ecd_robot.world.tasks import TaskState, sample_task_state, task_scene


class TaskWorld:
    """One Table IV task's scene, its sampled state, and its ground truth."""

    def __init__(self, task: str) -> None:
        self.scene = task_scene(task)  # an unknown task fails here, before any port opens
        self.model = build_scene(task)
        self.state: TaskState | None = None

    def arm(self) -> MujocoUR5eDriver:
        """The emulated arm, standing in this scene (the deployment's gripper settings)."""
        return MujocoUR5eDriver(
            model=self.model, gripper_speed=0.02, grip_force=self.scene.grip_force
        )

    def place(self, arm: MujocoUR5eDriver, seed: int) -> None:
        """A fresh task state (objects and goal), as an episode with `seed` starts."""
        self.state = sample_task_state(self.scene, np.random.default_rng(seed))
        place(self.model, arm.data, self.scene, self.state)

    def truth(self, arm: MujocoUR5eDriver) -> dict[str, object]:
        """Objects and goal in Meta-World coordinates, and Meta-World's success test."""
        if self.state is None:
            return {"placed": False}
        objects = [
            object_position_mw(self.model, arm.data, self.scene, i).tolist()
            for i in range(len(self.scene.objects))
        ]
        success, distance = task_success(self.model, arm.data, self.scene, self.state)
        return {
            "placed": True, "objects_mw": objects, "goal_mw": list(map(float, self.state.goal)),
            "success": bool(success), "distance_m": float(distance),
        }  # fmt: skip
