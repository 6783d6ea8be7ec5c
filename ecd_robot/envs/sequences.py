"""Continual World task sequences over Meta-World v3 task names."""

from __future__ import annotations

from functools import cache

from ecd_robot.errors import ConfigError, UnknownNameError

# Continual World's CW10 order (awarelab/continual_world, tasks.py), ported to the v3 names.
CW10: tuple[str, ...] = (
    "hammer-v3",
    "push-wall-v3",
    "faucet-close-v3",
    "push-back-v3",
    "stick-pull-v3",
    "handle-press-side-v3",
    "push-v3",
    "shelf-place-v3",
    "window-close-v3",
    "peg-unplug-side-v3",
)
# CW20 is CW10 twice; each of the 20 positions gets its own head and entropy coefficient.
CW20: tuple[str, ...] = CW10 + CW10

NAMED_SEQUENCES: dict[str, tuple[str, ...]] = {"cw10": CW10, "cw20": CW20}


@cache
def metaworld_task_names() -> tuple[str, ...]:
    """All Meta-World v3 task names known to the installed metaworld package, sorted."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return tuple(sorted(ALL_V3_ENVIRONMENTS))


def validate_task_name(name: str) -> str:
    """Return `name` if it is a Meta-World v3 task or a `ur5e:` task scene (`envs.task_names`),
    else raise with the valid names."""
    from ecd_robot.envs.task_names import is_ur5e_task, validate_ur5e_task

    if is_ur5e_task(name):
        return validate_ur5e_task(name)
    valid = metaworld_task_names()
    if name not in valid:
        raise UnknownNameError("task", name, list(valid))
    return name


def resolve_sequence(spec: str) -> tuple[str, ...]:
    """Turn a sequence spec into task names.

    Accepted forms: a named sequence (`cw10`, `cw20`), `single:TASK` for a single-task reference
    run, or a comma-separated list of task names: Meta-World v3 tasks, and `ur5e:TASK` for a
    task on the UR5e model (`envs.task_names`).
    """
    text = spec.strip()
    if not text:
        raise ConfigError("empty task sequence; give cw10, cw20, single:TASK or a task list")
    if text.lower() in NAMED_SEQUENCES:
        return NAMED_SEQUENCES[text.lower()]
    if text.startswith("single:"):
        return (validate_task_name(text.removeprefix("single:").strip()),)
    names = [part.strip() for part in text.split(",")]
    if any(not name for name in names):
        raise ConfigError(f"task sequence {spec!r} has an empty entry between commas")
    return tuple(validate_task_name(name) for name in names)
