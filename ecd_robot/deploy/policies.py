"""The policies a deployment runs, as the closed loop calls them: Meta-World's scripted experts
and trained checkpoints, each with the action scale its training assumed."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ecd_robot.envs.metaworld_env import OBS12_INDICES
from ecd_robot.errors import ConfigError
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M
from ecd_robot.world.tasks import TASKS, task_scene

if TYPE_CHECKING:  # torch loads only for a checkpoint: the scripted experts never need it
    from ecd_robot.policy import Policy

ActionFn = Callable[[np.ndarray], np.ndarray]  # 12-D observation -> 4-D action


@dataclass(frozen=True)
class PolicyHead:
    """One task's policy as deployment runs it: `act` maps the 12-D observation to a 4-D
    action, of which the first three move the hand `action_scale_m` metres each at full scale
    (the checkpoint says so; Meta-World's 1 cm for every policy trained there)."""

    act: ActionFn
    action_scale_m: float = METAWORLD_ACTION_SCALE_M

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act(obs)


def scripted_policy(task: str) -> PolicyHead:
    """Meta-World's scripted expert for `task`, fed our 12-D observation (zeros elsewhere)."""
    from ecd_robot.envs.expert import scripted_policy as metaworld_policy

    expert = metaworld_policy(task)

    def act(obs12: np.ndarray) -> np.ndarray:
        obs39 = np.zeros(39)
        obs39[OBS12_INDICES] = obs12
        with warnings.catch_warnings():  # its P gains exceed 1 by design; actions are clipped
            warnings.filterwarnings("ignore", message="Constant.*may be too high")
            return np.asarray(expert.get_action(obs39), dtype=float)

    return PolicyHead(act)


def checkpoint_policy(policy: Policy, task: str) -> PolicyHead:
    """A loaded policy's deterministic action through `task`'s head, refused where it has no
    such head or expects another observation layout than the UR5e scenes build."""
    if task not in policy.meta.tasks:
        raise ConfigError(f"policy {policy.path} has no head for {task}; its tasks: "
                          f"{', '.join(policy.meta.tasks)}")  # fmt: skip
    if policy.meta.obs_layout != "cw12":
        raise ConfigError(
            f"policy {policy.path} expects observation layout {policy.meta.obs_layout!r}; the "
            "UR5e scenes build the 12-D cw12 layout"
        )
    head = policy.meta.tasks.index(task)
    act = lambda obs: policy.act(obs, head, deterministic=True)  # noqa: E731
    return PolicyHead(act, policy.meta.action_scale_m)


@dataclass(frozen=True)
class DeployPolicy:
    """What `--policy` names, opened once: Meta-World's scripted experts or a checkpoint."""

    name: str  # "scripted", or the checkpoint's path
    tasks: tuple[str, ...]  # the tasks it has a head for
    info: dict[str, str]  # what recordings say of it: its path and SHA-256
    checkpoint: Policy | None = None  # None: the scripted experts

    def head(self, task: str) -> PolicyHead:
        """The policy for `task` as the loop runs it; an unknown task fails first, listing the
        scene tasks."""
        task_scene(task)
        if self.checkpoint is None:
            return scripted_policy(task)
        return checkpoint_policy(self.checkpoint, task)


def open_policy(ref: str, checkpoint: Path | None = None) -> DeployPolicy:
    """'scripted' (Meta-World's expert for every scene task) or anything `load_policy` takes;
    the checkpoint file is read and hashed once."""
    if ref == "scripted":
        info = {"policy": "scripted (Meta-World's expert)"}
        return DeployPolicy("scripted", tuple(sorted(TASKS)), info)
    from ecd_robot.policy import load_policy

    policy = load_policy(ref, checkpoint)
    info = {"policy": str(policy.path), "policy_sha256": policy.sha256}
    return DeployPolicy(str(policy.path), policy.tasks, info, policy)
