"""A finished task's memory: transitions plus the old policy's Gaussian on their states.

Saved as `memories/task-XX-NAME.npz` in the run directory (loaded without pickle).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ecd_robot.errors import NPZ_DAMAGE, CheckpointError
from ecd_robot.outputs import replace_atomically
from ecd_robot.rl.replay import Batch

ARRAYS = ("obs", "action", "next_obs", "reward", "done", "mu_old", "log_std_old")


@dataclass
class TaskMemory:
    """(s, a, s', r, d) of one old task and (mu, log sigma) of its policy head on s."""

    task_index: int
    task_name: str
    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    mu_old: np.ndarray
    log_std_old: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.obs)
        for name in ARRAYS:
            if len(getattr(self, name)) != n:
                raise CheckpointError(f"memory of task {self.task_name}: {name} has wrong length")

    def __len__(self) -> int:
        return len(self.obs)

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        out = {prefix + name: getattr(self, name) for name in ARRAYS}
        out[prefix + "task_index"] = np.int64(self.task_index)
        out[prefix + "task_name"] = np.str_(self.task_name)
        return out

    @staticmethod
    def from_arrays(data: dict[str, np.ndarray], prefix: str = "") -> TaskMemory:
        return TaskMemory(
            task_index=int(data[prefix + "task_index"]),
            task_name=str(data[prefix + "task_name"]),
            **{name: np.asarray(data[prefix + name]) for name in ARRAYS},
        )

    def save(self, path: Path) -> None:
        arrays = self.to_arrays()
        replace_atomically(path, lambda tmp: np.savez(tmp, **arrays))

    @staticmethod
    def load(path: Path, tasks: tuple[str, ...] | None = None) -> TaskMemory:
        """Load a memory file; with `tasks`, refuse one from another task sequence."""
        try:
            with np.load(path, allow_pickle=False) as data:
                memory = TaskMemory.from_arrays({k: data[k] for k in data.files})
        except NPZ_DAMAGE as exc:
            raise CheckpointError(f"memory file {path} is missing or corrupt: {exc}") from exc
        if tasks is not None and (
            memory.task_index >= len(tasks) or tasks[memory.task_index] != memory.task_name
        ):
            raise CheckpointError(
                f"memory file {path} belongs to task {memory.task_index} ({memory.task_name}), "
                f"which is not in this run's sequence at that position"
            )
        return memory


class MemoryBank:
    """All memories of a run, concatenated as tensors for fast minibatch sampling."""

    def __init__(self) -> None:
        self.memories: list[TaskMemory] = []
        self._tensors: dict[str, torch.Tensor] = {}

    def __len__(self) -> int:
        return sum(len(m) for m in self.memories)

    def add(self, memory: TaskMemory) -> None:
        self.memories.append(memory)
        self._tensors = {}

    def tensors(self, device: torch.device) -> dict[str, torch.Tensor]:
        if not self._tensors:
            cat = {
                name: np.concatenate([getattr(m, name) for m in self.memories]) for name in ARRAYS
            }
            cat["task"] = np.concatenate(
                [np.full(len(m), m.task_index, dtype=np.int64) for m in self.memories]
            )
            self._tensors = {k: torch.from_numpy(v).to(device) for k, v in cat.items()}
        return self._tensors

    def sample(
        self, rng: np.random.Generator, n: int, device: torch.device
    ) -> dict[str, torch.Tensor]:
        """n rows uniformly over all stored transitions of all old tasks."""
        t = self.tensors(device)
        idx = torch.from_numpy(rng.integers(0, len(t["task"]), size=n)).to(device)
        return {k: v[idx] for k, v in t.items()}

    def sample_batch(self, rng: np.random.Generator, n: int, device: torch.device) -> Batch:
        rows = self.sample(rng, n, device)
        return Batch(
            rows["obs"],
            rows["action"],
            rows["reward"],
            rows["next_obs"],
            rows["done"],
            rows["task"],
        )

    def state_arrays(self) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {"memory_count": np.int64(len(self.memories))}
        for i, m in enumerate(self.memories):
            out.update(m.to_arrays(prefix=f"memory{i}."))
        return out

    def load_state_arrays(self, data: dict[str, np.ndarray]) -> None:
        self.memories = [
            TaskMemory.from_arrays(data, prefix=f"memory{i}.")
            for i in range(int(data.get("memory_count", 0)))
        ]
        self._tensors = {}
