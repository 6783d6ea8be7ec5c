"""The UR5e task scenes as Gymnasium environments, registered on import as `ecd/ur5e-<task>`:

    import gymnasium
    env = gymnasium.make("ecd_robot.deploy.ur5e_gym:ecd/ur5e-push-v3")  # imports, then makes
    env = gymnasium.make("ecd/ur5e-hammer-v3", perception="camera")  # once imported

Each wraps `UR5eTaskEnv` (the whole deployment stack per step; see there): a 12-D observation
box in Meta-World coordinates, a 4-D action box in [-1, 1], Meta-World's reward, `info` with
`success` (this step), `episode_success` and, when a stop or lost markers end the episode
(`terminated`), `ended_by` and `cause`. The 200-step limit truncates.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from ecd_robot.deploy.ur5e_env import UR5eTaskEnv
from ecd_robot.envs.metaworld_env import ACTION_DIM, EPISODE_STEPS
from ecd_robot.envs.task_names import UR5E_PREFIX, metaworld_twin, ur5e_task_names

GYM_NAMESPACE = "ecd"


def gym_id(task: str) -> str:
    """`push-v3` or `ur5e:push-v3` -> `ecd/ur5e-push-v3`."""
    return f"{GYM_NAMESPACE}/ur5e-{metaworld_twin(task)}"


class UR5eGymEnv(gymnasium.Env):
    """A `ur5e:` task as a Gymnasium environment."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: str, perception: str = "truth", seed: int = 0) -> None:
        name = task if task.startswith(UR5E_PREFIX) else UR5E_PREFIX + task
        self.env = UR5eTaskEnv(name, seed=seed, perception=perception)
        # Meta-World's observation bounds are the workspace's; ours are left open.
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.env.obs_dim,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.env.reseed(seed)
        return self.env.reset(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        step = self.env.step(action)
        info = {"success": step.success, "episode_success": self.env.episode_success,
                **self.env.last_info}  # fmt: skip
        return step.obs, step.reward, step.terminated, step.truncated, info

    def close(self) -> None:
        self.env.close()


def register_envs() -> None:
    """Register every UR5e task under `ecd/ur5e-<task>` (idempotent)."""
    for name in ur5e_task_names():
        env_id = gym_id(name)
        if env_id not in gymnasium.registry:
            # The wrapped environment truncates at 200 steps itself; Gymnasium's own time
            # limit is set to the same so `spec.max_episode_steps` tells the truth.
            gymnasium.register(env_id, entry_point=UR5eGymEnv,
                               kwargs={"task": name}, max_episode_steps=EPISODE_STEPS)  # fmt: skip


register_envs()
