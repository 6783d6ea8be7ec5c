"""The method registry: every continual method by the name used in the paper's tables."""

from __future__ import annotations

from ecd_robot.config import TrainConfig
from ecd_robot.continual.methods import ContinualMethod, Finetune, PerfectMemory
from ecd_robot.continual.replay_methods import REPLAY_METHODS
from ecd_robot.errors import UnknownNameError

METHODS: dict[str, type[ContinualMethod]] = {
    cls.name: cls for cls in (Finetune, PerfectMemory, *REPLAY_METHODS)
}


def make_method(config: TrainConfig, num_tasks: int) -> ContinualMethod:
    if config.method not in METHODS:
        raise UnknownNameError("method", config.method, sorted(METHODS))
    return METHODS[config.method](config, num_tasks)
