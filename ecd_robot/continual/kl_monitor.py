"""Each memory's KL during training (`replay.kl_monitor_every`): how far every old head is from
the Gaussians its memory stored, between two evaluations.

The KL term of a training step samples a few rows from all memories together, and the log keeps
only its mean over an evaluation interval, so a term that jumps (a window mean of 354 in one
continual-BC run) does not say which task's head moved, or when. The monitor measures each
memory on its own, every N updates, on the same fixed states each time (the memory's first
`kl_monitor_states`), with the run's KL direction and floor: the value the term would give that
task's head. Forward passes only, and no random numbers: a monitored run trains exactly as an
unmonitored one.

Each evaluation row gets `memory_kl`: per task name, the mean, largest and last value over the
checks since the row before (a resumed run's first interval counts from the resume).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ecd_robot.continual.memory import TaskMemory
from ecd_robot.rl.networks import MultiHeadActor
from ecd_robot.rl.policy_kl import distillation_loss


@dataclass
class _Fixed:
    """One memory's monitored rows, as tensors on the learner's device."""

    obs: torch.Tensor
    task: torch.Tensor
    mu_old: torch.Tensor
    log_std_old: torch.Tensor


@dataclass
class KlMonitor:
    every: int  # updates between two checks
    states: int  # states per memory
    direction: str
    log_std_floor: float
    _fixed: dict[int, _Fixed] = field(default_factory=dict)
    _values: dict[str, list[float]] = field(default_factory=dict)

    def after_update(
        self, updates: int, actor: MultiHeadActor, memories: list[TaskMemory], device: torch.device
    ) -> None:
        """Check every memory when `updates` (the run's update count) is a multiple of `every`."""
        if updates % self.every or not memories:
            return
        with torch.no_grad():
            for memory in memories:
                rows = self._rows(memory, device)
                kl = distillation_loss(
                    actor, rows.obs, rows.task, rows.mu_old, rows.log_std_old,
                    self.direction, self.log_std_floor,
                )  # fmt: skip
                self._values.setdefault(memory.task_name, []).append(float(kl))

    def row(self) -> dict[str, dict[str, float]]:
        """Per task: mean, max and last KL over the checks since the last row; then starts over."""
        out = {
            name: {
                "mean": sum(values) / len(values),
                "max": max(values),
                "last": values[-1],
                "checks": len(values),
            }
            for name, values in self._values.items()
        }
        self._values = {}
        return out

    def _rows(self, memory: TaskMemory, device: torch.device) -> _Fixed:
        if memory.task_index not in self._fixed:  # a memory never changes once built
            n = min(self.states, len(memory))

            def tensor(array) -> torch.Tensor:
                return torch.as_tensor(array[:n], dtype=torch.float32, device=device)

            self._fixed[memory.task_index] = _Fixed(
                tensor(memory.obs),
                torch.full((n,), memory.task_index, dtype=torch.long, device=device),
                tensor(memory.mu_old),
                tensor(memory.log_std_old),
            )
        return self._fixed[memory.task_index]
