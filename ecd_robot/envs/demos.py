"""Demonstrations each task of a run starts from: the scripted expert, or `ecd collect` files.

Two sources, one format (`ExpertDataset`, the `ecd collect` file):
- scripted (`--demos N`): N episodes of Meta-World's hand-written expert for the task, with
  Gaussian action noise `demo_noise`, collected once per (task, N, noise, seed, layout) and kept
  in `demo_cache`;
- a directory (`--demos-dir DIR`): every `DIR/TASK.npz` or `DIR/TASK-*.npz` file of the task
  (several files are concatenated in name order, e.g. teleoperation sessions); `--demos N` then
  takes the first N episodes, 0 takes all.

Everything a run will read is checked by `DemoSource.check` when its config is validated, so a
wrong file is refused with one line before anything trains or is written.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecd_robot.envs.expert import ExpertDataset, collect_expert_data
from ecd_robot.envs.metaworld_env import EPISODE_STEPS, observation_dim
from ecd_robot.envs.seeding import episode_seed
from ecd_robot.envs.task_envs import EnvOptions, ur5e_env_options
from ecd_robot.envs.task_names import file_stem, is_ur5e_task, metaworld_twin
from ecd_robot.errors import CheckpointError, ConfigError

# Demonstration seeds are drawn apart from training (100_003) and evaluation (7919) streams.
DEMO_SEED_STREAM = 200_003


def has_scripted_expert(task: str) -> bool:
    from metaworld.policies import ENV_POLICY_MAP

    return metaworld_twin(task) in ENV_POLICY_MAP


def tasks_without_expert(tasks: tuple[str, ...]) -> list[str]:
    """The tasks (each once, in order) that Meta-World has no scripted expert for."""
    return [t for t in dict.fromkeys(tasks) if not has_scripted_expert(t)]


def demo_files(directory: Path, task: str) -> list[Path]:
    """The files of `task` in a demos directory: TASK.npz and TASK-*.npz, in name order.

    `push-v3-*` never matches `push-wall-v3.npz`: the task name is followed by '.' or '-'.
    """
    return sorted(
        p for p in directory.glob("*.npz") if p.stem == task or p.stem.startswith(task + "-")
    )


def _checked(data: ExpertDataset, path: Path, task: str, obs_layout: str) -> ExpertDataset:
    """Refuse a file of another task or layout, an empty one, or one with inconsistent arrays."""
    if data.meta.get("task") != task:
        raise CheckpointError(
            f"demonstrations file {path} holds task {data.meta.get('task')!r}, not {task}"
        )
    if data.meta.get("obs_layout") != obs_layout:
        raise CheckpointError(
            f"demonstrations file {path} has observation layout {data.meta.get('obs_layout')!r}; "
            f"this run uses {obs_layout} (collect it again with --obs-layout {obs_layout})"
        )
    n, dim = len(data.obs), observation_dim(obs_layout)
    if n == 0:
        raise CheckpointError(f"demonstrations file {path} holds no transitions")
    shapes = {"obs": (n, dim), "next_obs": (n, dim), "action": (n, 4)}
    for name, shape in shapes.items():
        if getattr(data, name).shape != shape:
            raise CheckpointError(
                f"demonstrations file {path}: {name} has shape {getattr(data, name).shape}, "
                f"expected {shape}"
            )
    for name in ("reward", "done", "episode"):
        if getattr(data, name).shape != (n,):
            raise CheckpointError(f"demonstrations file {path}: {name} has the wrong length")
    if data.expert_action is not None and data.expert_action.shape != (n, 4):
        raise CheckpointError(f"demonstrations file {path}: expert_action has the wrong shape")
    for name in ("obs", "action", "next_obs", "reward", "expert_action"):
        value = getattr(data, name)
        if value is not None and not np.all(np.isfinite(value)):
            raise CheckpointError(f"demonstrations file {path}: {name} holds NaN or inf")
    if np.any(np.abs(data.action) > 1.0 + 1e-6) or np.any(np.abs(data.labels) > 1.0 + 1e-6):
        raise CheckpointError(f"demonstrations file {path}: actions outside [-1, 1]")
    return data


def _concat(parts: list[ExpertDataset], episodes: int) -> ExpertDataset:
    """Concatenate datasets (episode ids renumbered in order), keeping the first `episodes`
    (all when 0)."""
    names = ("obs", "action", "reward", "next_obs", "done", "episode", "expert_action")
    fields: dict[str, list[np.ndarray]] = {k: [] for k in names}
    success: list[np.ndarray] = []
    offset = 0
    for part in parts:
        _, ids = np.unique(part.episode, return_inverse=True)
        for name in fields:
            value = part.labels if name == "expert_action" else getattr(part, name)
            fields[name].append(ids + offset if name == "episode" else value)
        success.append(part.episode_success)
        offset += int(ids.max()) + 1
    arrays = {k: np.concatenate(v) for k, v in fields.items()}
    episode_success = np.concatenate(success)
    if episodes:
        keep = arrays["episode"] < episodes
        arrays = {k: v[keep] for k, v in arrays.items()}
        episode_success = episode_success[:episodes]
    meta = dict(parts[0].meta, episodes=int(arrays["episode"].max()) + 1)
    return ExpertDataset(**arrays, episode_success=episode_success, meta=meta)  # labels joined


@dataclass(frozen=True)
class DemoSource:
    """Where one run's demonstrations come from (built from its config)."""

    episodes: int
    directory: Path | None
    noise: float
    cache: Path
    obs_layout: str
    run_seed: int
    env_options: EnvOptions = ()  # how ur5e: tasks' environments are built

    @property
    def enabled(self) -> bool:
        return self.episodes > 0 or self.directory is not None

    def _dir_parts(self, task: str) -> list[tuple[Path, ExpertDataset]]:
        assert self.directory is not None
        files = demo_files(self.directory, task)
        if not files:
            raise ConfigError(
                f"no demonstrations for {task} in {self.directory} (expected {task}.npz or "
                f"{task}-*.npz, as written by: ecd collect --task {task} --out "
                f"{self.directory}/{task}.npz)"
            )
        return [(p, _checked(ExpertDataset.load(p), p, task, self.obs_layout)) for p in files]

    def check(self, tasks: tuple[str, ...]) -> None:
        """Raise a one-line error if any task's demonstrations cannot be had as configured."""
        if self.directory is not None:
            if not self.directory.is_dir():
                raise ConfigError(f"demos directory {self.directory} does not exist")
            for task in dict.fromkeys(tasks):
                parts = self._dir_parts(task)
                have = sum(len(d.episode_success) for _, d in parts)
                if self.episodes > have:
                    raise ConfigError(
                        f"--demos {self.episodes} asks for more episodes of {task} than "
                        f"{self.directory} holds ({have})"
                    )
            return
        missing = tasks_without_expert(tasks)
        if missing:
            raise ConfigError(
                f"no scripted expert for {', '.join(missing)}: --demos needs one; record "
                "demonstrations and pass them with --demos-dir"
            )

    def transitions_bound(self, tasks: tuple[str, ...]) -> int:
        """The most demonstration transitions any one task brings (sizes the buffers)."""
        if self.directory is None:
            return self.episodes * EPISODE_STEPS
        return max(len(self.load(task, i)) for i, task in enumerate(tasks))

    def load(self, task: str, task_index: int) -> ExpertDataset:
        """The demonstrations of the task at position `task_index` of the sequence."""
        if self.directory is not None:
            return _concat([d for _, d in self._dir_parts(task)], self.episodes)
        seed = episode_seed(self.run_seed, DEMO_SEED_STREAM, task_index, 0) % 2**31
        name = f"{file_stem(task)}-{self.obs_layout}-e{self.episodes}-n{self.noise}-s{seed}"
        if is_ur5e_task(task) and self.env_options not in ((), ur5e_env_options()):
            # Demonstrations under other perception or perturbations are other data.
            name += "-" + hashlib.sha256(repr(self.env_options).encode()).hexdigest()[:10]
        name += ".npz"
        path = self.cache / name
        # Runs side by side (a sweep's ecd and pd of one seed) want the same entry at the same
        # moment: the first collects it, the others wait and read it.
        with _entry_lock(path):
            data = self._cached(path, task)
            if data is None:
                data = collect_expert_data(
                    task, self.episodes, self.noise, seed, self.obs_layout, self.env_options
                )
                with contextlib.suppress(OSError):  # unwritable: re-collected next time
                    data.save(path)
        return data

    def _cached(self, path: Path, task: str) -> ExpertDataset | None:
        """The cache entry, or None when it is missing, damaged or lacks expert labels."""
        if not path.is_file():
            return None
        try:
            data = _checked(ExpertDataset.load(path), path, task, self.obs_layout)
        except CheckpointError:
            return None  # a damaged cache entry is collected again
        return data if data.expert_action is not None else None


@contextlib.contextmanager
def _entry_lock(path: Path) -> Iterator[None]:
    """An exclusive lock on a cache entry across processes (flock, released if a holder dies);
    a cache that cannot hold the lock file is used unlocked, as before."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # Opened here so that only opening is guarded; the with below closes it.
        handle = open(path.with_name(f".{path.name}.lock"), "a")  # noqa: SIM115
    except OSError:
        yield
        return
    with handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # Ctrl-C interrupts the wait
        yield


def demo_source(config) -> DemoSource:
    """The demonstration source a TrainConfig describes."""
    d = config.demo
    return DemoSource(
        episodes=d.demos,
        directory=Path(d.demos_dir) if d.demos_dir else None,
        noise=d.demo_noise,
        cache=Path(d.demo_cache),
        obs_layout=config.obs_layout,
        run_seed=config.seed,
        env_options=ur5e_env_options(config.ur5e_perception, config.ur5e_randomize),
    )
