"""Replay storage: a preallocated FIFO buffer of transitions tagged with their task index."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ecd_robot.errors import NPZ_DAMAGE, CheckpointError

FIELDS = ("obs", "action", "reward", "next_obs", "done", "task")


@dataclass
class Batch:
    """A training batch as tensors. `done` is 1 only for true terminations (never time limits)."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    done: torch.Tensor
    task: torch.Tensor

    @staticmethod
    def concat(parts: list[Batch]) -> Batch:
        return Batch(*(torch.cat([getattr(p, f) for p in parts]) for f in FIELDS))


class ReplayBuffer:
    """FIFO ring buffer; once full, the oldest transitions are overwritten."""

    def __init__(self, obs_dim: int, action_dim: int, capacity: int) -> None:
        self.obs_dim = obs_dim
        self.action_dim = action_dim
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros((capacity, action_dim), np.float32)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.done = np.zeros(capacity, np.float32)
        self.task = np.zeros(capacity, np.int64)
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool,
        task: int,
    ) -> None:
        i = self.ptr
        self.obs[i] = obs
        self.action[i] = action
        self.reward[i] = reward
        self.next_obs[i] = next_obs
        self.done[i] = done
        self.task[i] = task
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def extend(self, rows: dict[str, np.ndarray], actions: np.ndarray, task: int) -> None:
        """Add transitions given as arrays (`obs`, `reward`, `next_obs`, `done`) with
        `actions`, all of task `task`, in order."""
        for k in range(len(actions)):
            self.add(rows["obs"][k], actions[k], float(rows["reward"][k]), rows["next_obs"][k],
                     bool(rows["done"][k]), task)  # fmt: skip

    def clear(self) -> None:
        self.ptr = 0
        self.size = 0

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        return rng.integers(0, self.size, size=n)

    def sample(self, rng: np.random.Generator, n: int, device: torch.device) -> Batch:
        return self.gather(self.sample_indices(rng, n), device)

    def gather(self, idx: np.ndarray, device: torch.device) -> Batch:
        arrays = (self.obs, self.action, self.reward, self.next_obs, self.done, self.task)
        return Batch(*(torch.from_numpy(a[idx]).to(device) for a in arrays))

    def copy_from(self, other: ReplayBuffer) -> None:
        """Hold `other`'s transitions at the same positions, so that the same sampled indices
        give the same rows (a branched run's buffer: continual/branching.py)."""
        wrapped = other.size == other.capacity and other.ptr != 0
        if other.size > self.capacity or (wrapped and other.capacity != self.capacity):
            raise CheckpointError(
                f"a buffer of {other.size:,} rows (capacity {other.capacity:,}, wrapped: "
                f"{wrapped}) cannot be held row for row in one of capacity {self.capacity:,}"
            )
        for f in FIELDS:
            getattr(self, f)[: other.size] = getattr(other, f)[: other.size]
        self.size = other.size
        self.ptr = other.ptr if wrapped else other.size % self.capacity

    def arrays(self) -> dict[str, np.ndarray]:
        """The stored transitions in insertion order (oldest first)."""
        order = np.arange(self.size)
        if self.size == self.capacity:
            order = (order + self.ptr) % self.capacity
        return {f: getattr(self, f)[order] for f in FIELDS}

    def save(self, path: Path) -> None:
        """Write the filled part as an uncompressed npz (loaded later without pickle)."""
        data = self.arrays() if self.size < self.capacity else {f: getattr(self, f) for f in FIELDS}
        np.savez(path, ptr=np.int64(self.ptr), size=np.int64(self.size), **data)

    def load(self, path: Path) -> None:
        try:
            with np.load(path, allow_pickle=False) as data:
                size, ptr = int(data["size"]), int(data["ptr"])
                if size > self.capacity or data["obs"].shape[1:] != (self.obs_dim,):
                    raise CheckpointError(f"{path}: buffer shape does not match this run's config")
                for f in FIELDS:
                    getattr(self, f)[: len(data[f])] = data[f]
        except NPZ_DAMAGE as exc:
            raise CheckpointError(f"{path} is missing or corrupt: {exc}") from exc
        self.size = size
        self.ptr = ptr if size == self.capacity else size % self.capacity
