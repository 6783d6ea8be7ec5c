"""Each memory's KL during training (`replay.kl_monitor_every`): how far every old head is from
the Gaussians its memory stored, between two evaluations.

The KL term of a training step samples a few rows from all memories together, and the log keeps
only its mean over an evaluation interval, so a term that jumps (a window mean of 354 in one
continual-BC run) does not say which task's head moved, or when. The monitor measures each
memory on its own, every N updates, on the same fixed states each time (the memory's first
`kl_monitor_states`), with the run's KL direction and floor: the value the term would give that
task's head. Forward passes only, and no random numbers: a monitored run trains exactly as an
unmonitored one.

Each evaluation row gets `memory_kl`: per task name, the mean, largest and last of the memory's
mean KL over the checks since the row before, and the largest KL of any one state (a few states
far off show there long before they move a mean); a resumed run's first interval counts from the
resume.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from ecd_robot.continual.memory import TaskMemory
from ecd_robot.rl.networks import MultiHeadActor
from ecd_robot.rl.policy_kl import per_state_kl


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
    _means: dict[str, list[float]] = field(default_factory=dict)  # per check, over states
    _state_max: dict[str, float] = field(default_factory=dict)  # the largest one state gave

    def due(self, updates: int) -> bool:
        """Whether the run's update count `updates` calls for a check."""
        return updates % self.every == 0

    def check(
        self, actor: MultiHeadActor, memories: list[TaskMemory], device: torch.device
    ) -> None:
        """Every memory's KL to the current actor, now."""
        with torch.no_grad():
            for memory in memories:
                rows = self._rows(memory, device)
                kl = per_state_kl(
                    actor, rows.obs, rows.task, rows.mu_old, rows.log_std_old,
                    self.direction, self.log_std_floor,
                )  # fmt: skip
                name = memory.task_name
                self._means.setdefault(name, []).append(float(kl.mean()))
                self._state_max[name] = max(self._state_max.get(name, 0.0), float(kl.max()))

    def row(self) -> dict[str, dict[str, float]]:
        """Per task, over the checks since the last row (then it starts over): the mean, largest
        and last of the memory's mean KL, and the largest KL of any one state."""
        out = {
            name: {
                "mean": sum(means) / len(means),
                "max": max(means),
                "last": means[-1],
                "state_max": self._state_max[name],
                "checks": len(means),
            }
            for name, means in self._means.items()
        }
        self._means, self._state_max = {}, {}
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
