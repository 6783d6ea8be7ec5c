"""Task names beyond Meta-World's: `ur5e:TASK` is Meta-World task TASK on our UR5e model, in
its task scene (`world.tasks`). Kept apart from the environments so that validating a name never
builds one."""

from __future__ import annotations

from ecd_robot.errors import UnknownNameError

UR5E_PREFIX = "ur5e:"
# How a UR5e environment observes: the ground truth, or the rendered camera through ArUco.
PERCEPTIONS = ("truth", "camera")


def is_ur5e_task(name: str) -> bool:
    return name.startswith(UR5E_PREFIX)


def metaworld_twin(name: str) -> str:
    """The Meta-World task a task name stands for: `ur5e:push-v3` -> `push-v3` (its scripted
    expert, its success test, its reward); a Meta-World name is its own twin."""
    return name.removeprefix(UR5E_PREFIX)


def ur5e_task_names() -> tuple[str, ...]:
    """Every `ur5e:` task: the Meta-World tasks that have a UR5e scene (`world.tasks`)."""
    from ecd_robot.world.tasks import TASKS

    return tuple(UR5E_PREFIX + name for name in sorted(TASKS))


def validate_ur5e_task(name: str) -> str:
    if name not in ur5e_task_names():
        raise UnknownNameError("UR5e task", name, list(ur5e_task_names()))
    return name


def file_stem(name: str) -> str:
    """A task name as part of a file name (`ur5e:push-v3` -> `ur5e-push-v3`)."""
    return name.replace(":", "-")
