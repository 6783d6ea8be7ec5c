"""The policies a deployment runs, as the closed loop calls them: Meta-World's scripted experts
and trained checkpoints, each with the action scale its training assumed."""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ecd_robot.envs.metaworld_env import OBS12_INDICES
from ecd_robot.errors import ConfigError
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M
from ecd_robot.world.tasks import task_scene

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


def checkpoint_policy(ref, task: str) -> PolicyHead:
    """A trained policy's deterministic action through `task`'s head; `ref` is anything
    `resolve_policy` takes (a policy.pt, a run directory, a released policy or its name)."""
    from ecd_robot.policy import load_policy, resolve_policy

    path = resolve_policy(ref)
    policy = load_policy(path)
    if task not in policy.meta.tasks:
        raise ConfigError(
            f"policy {path} has no head for {task}; its tasks: {', '.join(policy.meta.tasks)}"
        )
    if policy.meta.obs_layout != "cw12":
        raise ConfigError(
            f"policy {path} expects observation layout {policy.meta.obs_layout!r}; the UR5e "
            "scenes build the 12-D cw12 layout"
        )
    head = policy.meta.tasks.index(task)
    act = lambda obs: policy.act(obs, head, deterministic=True)  # noqa: E731
    return PolicyHead(act, policy.meta.action_scale_m)


def describe_policy(policy: str) -> dict[str, str]:
    """What recordings say of a policy: 'scripted', or a checkpoint's path and SHA-256."""
    if policy == "scripted":
        return {"policy": "scripted (Meta-World's expert)"}
    import hashlib

    from ecd_robot.policy import resolve_policy

    checkpoint = resolve_policy(policy)
    digest = hashlib.sha256(checkpoint.read_bytes()).hexdigest()
    return {"policy": str(checkpoint), "policy_sha256": digest}


def policy_for_task(policy: str, task: str) -> PolicyHead:
    """'scripted' (Meta-World's expert for `task`) or a policy checkpoint's head for `task`;
    an unknown task fails first, listing the supported ones."""
    task_scene(task)
    return scripted_policy(task) if policy == "scripted" else checkpoint_policy(policy, task)
