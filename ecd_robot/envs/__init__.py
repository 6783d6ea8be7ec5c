"""Meta-World v3 task sequences with Continual World semantics."""

from ecd_robot.envs.metaworld_env import (
    ACTION_DIM,
    EPISODE_STEPS,
    OBS_LAYOUTS,
    ContinualWorldEnv,
    Step,
    observation_dim,
    project_observation,
)
from ecd_robot.envs.sequences import (
    CW10,
    CW20,
    NAMED_SEQUENCES,
    metaworld_task_names,
    resolve_sequence,
    validate_task_name,
)

__all__ = [
    "ACTION_DIM",
    "CW10",
    "CW20",
    "EPISODE_STEPS",
    "NAMED_SEQUENCES",
    "OBS_LAYOUTS",
    "ContinualWorldEnv",
    "Step",
    "metaworld_task_names",
    "observation_dim",
    "project_observation",
    "resolve_sequence",
    "validate_task_name",
]
