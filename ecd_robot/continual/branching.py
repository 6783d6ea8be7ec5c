"""Learning the first task once for many methods: a run that branches from another's first task.

Before its first task ends, a method has nothing to keep or replay, so most methods learn the
first task exactly as fine-tuning does: same batches, same updates, same RNG draws (the
committed rl2 runs of finetune, ecd, pd and full, seed 0, have the same evaluations to the
last digit through task 0). A method comparison therefore needs to learn it only once per seed:
the trunk run keeps its training state at the end of the first task's learning, before the
method's end-of-task step (`checkpoints/first-task-learned`), and each other method's run
starts there, builds its own memory of task 0 and goes on. The branched run equals the run the
method would have made from scratch, bit for bit (tests/test_branching.py checks every method
that says so); on a two-task sequence that halves the cost of every run but one per seed.

A run may branch from a trunk when its method `learns_first_task_as_finetune`, the trunk's
does too, and their configs agree in every field that is not a method's own (`METHOD_FIELDS`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ecd_robot.config import TrainConfig
from ecd_robot.continual.registry import check_train_config, method_class
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import CheckpointError, ConfigError

# Config fields that belong to the method: they may differ between a trunk and its branches.
# Everything else (sequence, seed, schedule, SAC, network, update backend, demonstrations)
# shapes the first task's learning and must be the same.
METHOD_FIELDS = ("method", "perfect_memory_batch_size", "replay", "reg")


def shared_fields(config: TrainConfig) -> dict[str, Any]:
    """The config as a dict without its method's own fields (the update backend resolved)."""
    data = check_train_config(config).to_dict()
    return {k: v for k, v in data.items() if k not in METHOD_FIELDS}


def branch_refusal(trunk: TrainConfig, config: TrainConfig) -> str | None:
    """Why a run of `config` cannot start from a run of `trunk`'s first task; None if it can."""
    for cfg in (trunk, config):
        if not method_class(cfg.method).learns_first_task_as_finetune:
            return f"method {cfg.method} learns the first task unlike finetune"
    if len(resolve_sequence(config.sequence)) < 2:
        return "the sequence has one task: there is nothing after the first to branch to"
    a, b = shared_fields(trunk), shared_fields(config)
    clashes = [f"{key} {a.get(key)!r} (trunk) vs {b.get(key)!r}" for key in sorted(set(a) | set(b))
               if a.get(key) != b.get(key)]  # fmt: skip
    if clashes:
        return "the configs differ outside the method's fields: " + "; ".join(clashes)
    return None


def first_task_checkpoint(trunk: RunDir) -> Path:
    """The trunk's kept first-task state, refused by name when absent or incomplete."""
    where = trunk.first_task_learned
    missing = trunk.missing_first_task_files()
    if missing:
        raise CheckpointError(
            f"{trunk.path} has no complete first-task state to branch from ({where} lacks "
            f"{', '.join(missing)}); train the trunk with --keep-first-task, past its first task"
        )
    return where


def check_branch(trunk: RunDir, config: TrainConfig) -> Path:
    """The trunk's first-task state for a run of `config`, or the error that says why not."""
    reason = branch_refusal(trunk.read_config(), config)
    if reason is not None:
        raise ConfigError(f"cannot branch from {trunk.path}: {reason}")
    return first_task_checkpoint(trunk)
