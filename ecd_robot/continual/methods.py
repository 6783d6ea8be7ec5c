"""Continual-learning methods as trainer plug-ins.

A method decides what is kept from each finished task and how it is replayed. The trainer calls
its hooks at fixed points; a method never edits the trainer:

- `check_config(config)` (a classmethod): refuse a config the method cannot run, before any
  work starts (`registry.make_method` and `registry.check_train_config` call it);
- `on_task_start(ctx)` / `on_task_end(ctx)`: before the first and after the last step of a task;
- `sample_batch(ctx)`: the batch for each update (mix memories into it here);
- `actor_kl` / `actor_loss` / `critic_loss` / `adjust_gradients` / `after_step`: the learner's
  `UpdateHooks`
  (rl/hooks.py), each with one meaning on every learner and update backend;
- `buffer_size_per_task()`: transitions kept of each finished task (the paper's metric);
- `state_arrays()` / `load_state_arrays()`: the method's own state for checkpoints (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import torch

from ecd_robot.config import CLONING_LEARNERS, TrainConfig
from ecd_robot.continual.memory import TaskMemory
from ecd_robot.errors import ConfigError
from ecd_robot.rl.bc import CLONING_HOOKS
from ecd_robot.rl.hooks import HOOKS
from ecd_robot.rl.policy_kl import KlTerm
from ecd_robot.rl.replay import Batch, ReplayBuffer
from ecd_robot.rl.sac import BACKEND_HOOKS, SAC


@dataclass
class TaskContext:
    """What a method sees of the run at a hook."""

    index: int
    name: str
    tasks: tuple[str, ...]
    sac: SAC
    buffer: ReplayBuffer
    rng: np.random.Generator
    config: TrainConfig


def _hook_appliers(config: TrainConfig) -> list[tuple[str, frozenset[str]]]:
    """(what updates the policy, the hooks it applies) for every learner a run of `config`
    trains with: the sac learner's update backend, plus cloning steps under --bc-warm-start."""
    if config.learner in CLONING_LEARNERS:
        return [(f"the {config.learner} learner", CLONING_HOOKS)]
    backend = config.sac.update_backend
    # An unknown backend is refused by TrainConfig.validate, not here.
    out = [(f"the {backend} update backend", BACKEND_HOOKS.get(backend, frozenset(HOOKS)))]
    if config.demo.bc_warm_start:
        out.append(("the cloning steps of --bc-warm-start", CLONING_HOOKS))
    return out


class ContinualMethod:
    """Base class: every hook the trainer and the learners call, each defaulting to "nothing
    extra" (no term, no memory), and the buffer reset at every task change."""

    name: ClassVar[str]  # the method's name in configs and in the paper's tables
    resets_buffer_on_task_change: ClassVar[bool] = True
    # The networks carry a per-weight owner task (PackNet): NetworkSpec.weight_owners.
    weight_owners: ClassVar[bool] = False
    # Until its first task ends the method trains exactly as finetune does (same batches,
    # updates and RNG draws), so its run may branch from another's first task
    # (continual/branching.py; tests/test_branching.py holds every method that says so to it).
    learns_first_task_as_finetune: ClassVar[bool] = True

    @classmethod
    def check_config(cls, config: TrainConfig) -> None:
        """Raise ConfigError if this method cannot run `config`. Here: every update hook the
        method implements must be applied by the learner that runs it, never left out."""
        implemented = cls.implemented_hooks()
        for who, applied in _hook_appliers(config):
            missing = sorted(implemented - applied)
            if missing:
                raise ConfigError(
                    f"method {cls.name} implements {', '.join(missing)}, which {who} does not "
                    "apply: it would be left out of every update"
                )

    @classmethod
    def implemented_hooks(cls) -> frozenset[str]:
        """The update hooks (rl/hooks.py) this method overrides: the ones that add something."""
        return frozenset(h for h in HOOKS if getattr(cls, h) is not getattr(ContinualMethod, h))

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        self.config = config
        self.num_tasks = num_tasks
        self._finished: list[int] = []

    def buffer_capacity(self, per_task: int) -> int:
        """Rows of the replay buffer, given the most transitions one task adds to it
        (its steps for SAC, its demonstrations for behaviour cloning)."""
        return min(self.config.sac.replay_size, per_task)

    def batch_size(self) -> int:
        return self.config.sac.batch_size

    def on_task_start(self, ctx: TaskContext) -> None:
        """Called before the first step of task `ctx.index`."""

    def on_task_end(self, ctx: TaskContext) -> None:
        """Called after the last step of task `ctx.index`, before its checkpoint."""
        self._finished.append(ctx.index)

    def sample_batch(self, ctx: TaskContext) -> Batch:
        return ctx.buffer.sample(ctx.rng, self.batch_size(), ctx.sac.device)

    def exploration_head(self) -> int | None:
        """The head that acts in the sac learner's first `start_steps` steps of a task instead
        of uniform random actions (ClonEx's best earlier policy); None: uniform random."""
        return None

    def actor_kl(self, sac: SAC, batch: Batch) -> KlTerm | None:
        """This update's policy-distillation KL term, given as data (the manual backends
        differentiate it by hand); None: no KL."""
        return None

    def actor_loss(self, sac: SAC, batch: Batch) -> torch.Tensor | None:
        """Any other extra term of the actor loss (added to the KL); None: none."""
        return None

    def critic_loss(self, sac: SAC, batch: Batch) -> torch.Tensor | None:
        """An extra term of the critic loss; None: none."""
        return None

    def adjust_gradients(self, sac: SAC, batch: Batch) -> None:
        """Rewrite the gradients in `.grad` before the optimiser step; default: leave them."""
        return None

    def after_step(self, sac: SAC) -> None:
        """Constrain the optimiser's step just taken (rewrite the weights); default: keep it."""
        return None

    def buffer_size_per_task(self) -> dict[int, int]:
        """Transitions kept of each finished task (task index -> count): the paper's per-task
        buffer size, `buffer_size_per_task` in summary.json (`kept_per_task` in metrics rows).
        Every method says what it keeps: there is no default."""
        raise NotImplementedError

    def memory_stats(self) -> dict[int, dict[str, float]]:
        """Scalars about each finished task's memory (e.g. distillation losses) for metrics."""
        return {}

    def task_memory(self, index: int) -> TaskMemory | None:
        """The memory built for task `index`, for the trainer to save in the run directory."""
        return None

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {"finished": np.asarray(self._finished, dtype=np.int64)}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        self._finished = [int(i) for i in arrays["finished"]]


class Finetune(ContinualMethod):
    """Plain sequential SAC, the lower bound (Continual World's fine-tuning): nothing is kept,
    the buffer is reset per task."""

    name = "finetune"

    def buffer_size_per_task(self) -> dict[int, int]:
        return dict.fromkeys(self._finished, 0)


class PerfectMemory(ContinualMethod):
    """Every transition of every task is kept and replayed; the buffer is never reset.

    Continual World's reservoir baseline: a buffer large enough for the whole run, batch 512.
    """

    name = "perfect_memory"
    resets_buffer_on_task_change = False
    learns_first_task_as_finetune = False  # its batches are larger from the first update on

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        self._kept: dict[int, int] = {}

    def buffer_capacity(self, per_task: int) -> int:
        return per_task * self.num_tasks

    def batch_size(self) -> int:
        return self.config.perfect_memory_batch_size

    def on_task_end(self, ctx: TaskContext) -> None:
        super().on_task_end(ctx)
        self._kept[ctx.index] = int(np.count_nonzero(ctx.buffer.arrays()["task"] == ctx.index))

    def buffer_size_per_task(self) -> dict[int, int]:
        return {i: self._kept.get(i, self.config.steps_per_task) for i in self._finished}

    def state_arrays(self) -> dict[str, np.ndarray]:
        kept = np.array([self._kept.get(i, -1) for i in self._finished], dtype=np.int64)
        return {**super().state_arrays(), "kept": kept}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        kept = arrays.get("kept", np.full(len(self._finished), -1))
        self._kept = {i: int(k) for i, k in zip(self._finished, kept, strict=True) if k >= 0}
