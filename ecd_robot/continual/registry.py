"""The method registry: every continual method by the name used in the paper's tables, and the
one full check of a run's config (its fields, then its method's own requirements)."""

from __future__ import annotations

import dataclasses

from ecd_robot.config import TrainConfig
from ecd_robot.continual.gpm import GPM
from ecd_robot.continual.methods import ContinualMethod, Finetune, PerfectMemory
from ecd_robot.continual.packnet import PackNet
from ecd_robot.continual.regularizers import REGULARIZERS
from ecd_robot.continual.replay_methods import REPLAY_METHODS
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.rl.settings import auto_update_backend

METHODS: dict[str, type[ContinualMethod]] = {
    cls.name: cls for cls in (Finetune, PerfectMemory, *REPLAY_METHODS, *REGULARIZERS, PackNet, GPM)
}


def method_class(name: str) -> type[ContinualMethod]:
    """The method called `name`; UnknownNameError lists the known ones."""
    if name not in METHODS:
        raise UnknownNameError("method", name, sorted(METHODS))
    return METHODS[name]


def check_train_config(config: TrainConfig) -> TrainConfig:
    """Raise ConfigError naming the first problem of a run's config, before any work starts:
    the method's name, every field (`TrainConfig.validate`), then what the method needs of
    them (`check_config`). Every caller that used to rely on `validate()` alone calls this.
    Returns the config to run: update backend "auto" resolved (`resolve_update_backend`)."""
    method = method_class(config.method)  # first, as the config's own check once did
    config.validate()
    check_ur5e_options(config)
    config = resolve_update_backend(config, method)
    method.check_config(config)
    return config


def resolve_update_backend(config: TrainConfig, method: type[ContinualMethod]) -> TrainConfig:
    """Update backend "auto": the machine's choice (`auto_update_backend`, compiled unless
    $ECD_UPDATE_BACKEND says otherwise) where the method runs with it, else autograd (PackNet,
    GPM). A run records the backend it got, so that resuming it keeps it."""
    if config.sac.update_backend != "auto":
        return config

    def with_backend(backend: str) -> TrainConfig:
        return dataclasses.replace(
            config, sac=dataclasses.replace(config.sac, update_backend=backend)
        )

    preferred = with_backend(auto_update_backend())
    try:
        method.check_config(preferred)
    except ConfigError:
        return with_backend("autograd")  # the caller's check_config says if that fails too
    return preferred


def check_ur5e_options(config: TrainConfig) -> None:
    """The ur5e: tasks' perception and perturbations: valid, and only for a sequence that has
    such tasks (elsewhere they would be silently ignored)."""
    from ecd_robot.envs import resolve_sequence
    from ecd_robot.envs.task_names import is_ur5e_task

    nominal = config.ur5e_perception == "truth" and not config.ur5e_randomize
    if nominal:
        return
    if not any(is_ur5e_task(t) for t in resolve_sequence(config.sequence)):
        raise ConfigError(
            "--ur5e-perception / --ur5e-randomize build ur5e: tasks' environments; the "
            f"sequence {config.sequence!r} has none"
        )
    from ecd_robot.envs.task_names import PERCEPTIONS
    from ecd_robot.world.perturbations import parse_randomization, refuse_camera_perturbations

    if config.ur5e_perception not in PERCEPTIONS:
        raise ConfigError(f"--ur5e-perception must be one of {', '.join(PERCEPTIONS)}, got "
                          f"{config.ur5e_perception!r}")  # fmt: skip
    spec = parse_randomization(config.ur5e_randomize)
    if config.ur5e_perception == "truth":
        refuse_camera_perturbations(spec, "--ur5e-perception truth")


def make_method(config: TrainConfig, num_tasks: int) -> ContinualMethod:
    """The run's method, after its own check of the config."""
    method = method_class(config.method)
    method.check_config(config)
    return method(config, num_tasks)
