"""Continual-learning methods as trainer plug-ins.

A method decides what is kept from each finished task and how it is replayed. The trainer calls
its hooks at fixed points; a method never edits the trainer:

- `on_task_start(ctx)` / `on_task_end(ctx)`: before the first and after the last step of a task;
- `sample_batch(ctx)`: the batch for each SAC update (mix memories into it here);
- `actor_loss` / `critic_loss` / `adjust_gradients`: the SAC `UpdateHooks`;
- `memory_sizes()`: transitions kept per finished task (the paper's per-task buffer size);
- `state_arrays()` / `load_state_arrays()`: the method's own state for checkpoints (numpy only).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ecd_robot.config import TrainConfig
from ecd_robot.continual.memory import TaskMemory
from ecd_robot.rl.replay import Batch, ReplayBuffer
from ecd_robot.rl.sac import SAC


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


class ContinualMethod:
    """Base class and the fine-tuning behaviour: nothing is kept, the buffer is reset per task."""

    name = "finetune"
    resets_buffer_on_task_change = True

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

    def actor_loss(self, sac: SAC, batch: Batch) -> torch.Tensor | None:
        return None

    def critic_loss(self, sac: SAC, batch: Batch) -> torch.Tensor | None:
        return None

    def adjust_gradients(self, sac: SAC, batch: Batch) -> None:
        return None

    def memory_sizes(self) -> dict[int, int]:
        """Transitions kept for each finished task (task index -> count)."""
        return dict.fromkeys(self._finished, 0)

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
    """Plain sequential SAC: the lower bound (Continual World's fine-tuning)."""

    name = "finetune"


class PerfectMemory(ContinualMethod):
    """Every transition of every task is kept and replayed; the buffer is never reset.

    Continual World's reservoir baseline: a buffer large enough for the whole run, batch 512.
    """

    name = "perfect_memory"
    resets_buffer_on_task_change = False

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

    def memory_sizes(self) -> dict[int, int]:
        return {i: self._kept.get(i, self.config.steps_per_task) for i in self._finished}

    def state_arrays(self) -> dict[str, np.ndarray]:
        kept = np.array([self._kept.get(i, -1) for i in self._finished], dtype=np.int64)
        return {**super().state_arrays(), "kept": kept}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        kept = arrays.get("kept", np.full(len(self._finished), -1))
        self._kept = {i: int(k) for i, k in zip(self._finished, kept, strict=True) if k >= 0}
