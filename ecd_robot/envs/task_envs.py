"""Which environment a task name stands for: a Meta-World v3 task (`push-v3`), or a UR5e task
scene (`ur5e:push-v3`: the same task on our UR5e model, through the whole deployment stack).

The UR5e environment (`deploy.ur5e_env.UR5eTaskEnv`) sits above envs/ in the layers, so it is
named here and imported on first use: the trainer, the evaluator and the expert rollouts ask
`make_task_env` and never need to know which kind of task they run.
"""

from __future__ import annotations

import importlib
from typing import Any

from ecd_robot.envs.metaworld_env import ContinualWorldEnv
from ecd_robot.envs.task_names import is_ur5e_task

_UR5E_ENV = "ecd_robot.deploy.ur5e_env:UR5eTaskEnv"


# How a run's ur5e: tasks are built: (("perception", ...), ("randomize", ...)), hashable so
# evaluation jobs and caches can carry it; () is the default (ground truth, no perturbation).
EnvOptions = tuple[tuple[str, str], ...]


def ur5e_env_options(perception: str = "truth", randomize: str = "") -> EnvOptions:
    return (("perception", perception), ("randomize", randomize))


def make_task_env(name: str, seed: int, obs_layout: str = "cw12", options: EnvOptions = ()) -> Any:
    """The environment of task `name` (ContinualWorldEnv's interface either way); `options`
    apply to ur5e: tasks only."""
    if is_ur5e_task(name):
        module, cls = _UR5E_ENV.split(":")
        env_cls = getattr(importlib.import_module(module), cls)
        return env_cls(name, seed=seed, obs_layout=obs_layout, **dict(options))
    return ContinualWorldEnv(name, seed=seed, obs_layout=obs_layout)
