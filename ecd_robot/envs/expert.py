"""Expert transitions from Meta-World's scripted policies, for offline distillation studies.

A dataset file (`.npz`, loaded without pickle) holds per-transition arrays `obs`, `action`
(the executed action, noise included), `reward`, `next_obs`, `done`, `episode`, and per-episode
`episode_success`, plus a JSON `meta` string (task, layout, noise, seed, episodes). Scripted
collections also hold `expert_action`, what the expert asked for before the noise: the label
behaviour cloning learns (DART: the noise visits the states the expert must recover from, the
clean label teaches the recovery instead of the noise). Recorded teleoperation has no such
array; its executed action is the label.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ecd_robot.envs.metaworld_env import project_observation
from ecd_robot.envs.sequences import validate_task_name
from ecd_robot.envs.task_envs import EnvOptions, make_task_env
from ecd_robot.envs.task_names import metaworld_twin
from ecd_robot.errors import NPZ_DAMAGE, CheckpointError, ConfigError
from ecd_robot.outputs import replace_atomically

TRANSITION_ARRAYS = ("obs", "action", "reward", "next_obs", "done", "episode")


@dataclass
class ExpertDataset:
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    done: np.ndarray
    episode: np.ndarray
    episode_success: np.ndarray
    meta: dict[str, Any] = field(default_factory=dict)
    expert_action: np.ndarray | None = None  # the noise-free action, where an expert gave one

    def __len__(self) -> int:
        return len(self.obs)

    @property
    def labels(self) -> np.ndarray:
        """The action behaviour cloning imitates: the expert's own where known."""
        return self.action if self.expert_action is None else self.expert_action

    @property
    def success_rate(self) -> float:
        return float(self.episode_success.mean()) if len(self.episode_success) else float("nan")

    def save(self, path: Path) -> None:
        arrays = {name: getattr(self, name) for name in TRANSITION_ARRAYS}
        if self.expert_action is not None:
            arrays["expert_action"] = self.expert_action
        meta = np.str_(json.dumps(self.meta))
        replace_atomically(
            path,
            lambda tmp: np.savez(tmp, episode_success=self.episode_success, meta=meta, **arrays),
        )

    @staticmethod
    def load(path: Path) -> ExpertDataset:
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in TRANSITION_ARRAYS}
                success = data["episode_success"]
                meta = json.loads(str(data["meta"]))
                expert = data["expert_action"] if "expert_action" in data.files else None
        except NPZ_DAMAGE as exc:  # json's errors are ValueErrors
            raise CheckpointError(f"dataset file {path} is missing or corrupt: {exc}") from exc
        if not isinstance(meta, dict):
            raise CheckpointError(f"dataset file {path} is corrupt: its meta is not a mapping")
        return ExpertDataset(**arrays, episode_success=success, meta=meta, expert_action=expert)


def scripted_policy(task_name: str) -> Any:
    """Meta-World's hand-written expert for a task (it reads the full 39-D observation); a
    `ur5e:` task's is its Meta-World twin's (the UR5e scene fills the 12 entries it observes)."""
    from metaworld.policies import ENV_POLICY_MAP

    validate_task_name(task_name)
    return ENV_POLICY_MAP[metaworld_twin(task_name)]()


# What rollouts execute: (39-D observation, the expert's clipped action) -> the action taken.
ActionChooser = Callable[[np.ndarray, np.ndarray], np.ndarray]


def expert_labelled_rollouts(
    task_name: str,
    episodes: int,
    choose: ActionChooser,
    seed: int,
    obs_layout: str = "cw12",
    env_options: EnvOptions = (),
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """`episodes` episodes in which `choose` picks every executed action while the scripted
    expert labels every visited state: per-transition arrays (`expert_action` included) and
    per-episode success. Expert collection and DAgger's aggregation both roll out through here.
    """
    env = make_task_env(task_name, seed=seed, obs_layout="full39", options=env_options)
    expert_policy = scripted_policy(task_name)
    rows: dict[str, list] = {name: [] for name in (*TRANSITION_ARRAYS, "expert_action")}
    success = []
    with warnings.catch_warnings():  # the experts' P gains exceed 1 by design; actions are clipped
        warnings.filterwarnings("ignore", message="Constant.*may be too high")
        for ep in range(episodes):
            obs = env.reset()
            while True:
                raw = expert_policy.get_action(obs.astype(np.float64))
                expert = np.clip(raw, -1.0, 1.0)
                action = np.clip(choose(obs, raw), -1.0, 1.0).astype(np.float32)
                step = env.step(action)
                rows["expert_action"].append(expert)
                rows["obs"].append(project_observation(obs.astype(np.float64), obs_layout))
                rows["action"].append(action)
                rows["reward"].append(step.reward)
                rows["next_obs"].append(
                    project_observation(step.obs.astype(np.float64), obs_layout)
                )
                rows["done"].append(float(step.terminated))
                rows["episode"].append(ep)
                obs = step.obs
                if step.truncated or step.terminated:
                    break
            success.append(env.episode_success)
    dtypes = {"reward": np.float32, "done": np.float32, "episode": np.int64}
    arrays = {k: np.asarray(v, dtype=dtypes.get(k, np.float32)) for k, v in rows.items()}
    return arrays, np.asarray(success, dtype=bool)


def collect_expert_data(
    task_name: str,
    episodes: int,
    noise: float = 0.0,
    seed: int = 0,
    obs_layout: str = "cw12",
    env_options: EnvOptions = (),
) -> ExpertDataset:
    """Roll out the scripted expert for `episodes` 200-step episodes with Gaussian action noise
    (a ur5e: task's environment built with `env_options`)."""
    if episodes <= 0:
        raise ConfigError(f"episodes must be positive, got {episodes}")
    if not noise >= 0:
        raise ConfigError(f"noise must be >= 0, got {noise}")
    rng = np.random.default_rng(seed)

    def noisy(_obs: np.ndarray, raw: np.ndarray) -> np.ndarray:
        return raw + rng.normal(scale=noise, size=raw.shape) if noise > 0 else raw

    arrays, success = expert_labelled_rollouts(
        task_name, episodes, noisy, seed, obs_layout, env_options
    )
    meta = {
        "task": task_name,
        "obs_layout": obs_layout,
        "noise": noise,
        "seed": seed,
        "episodes": episodes,
        "policy": type(scripted_policy(task_name)).__name__,
    }
    expert_action = arrays.pop("expert_action")
    return ExpertDataset(
        **arrays, episode_success=success, meta=meta, expert_action=expert_action,
    )  # fmt: skip


def load_or_collect(
    task_name: str, episodes: int, noise: float, cache: Path, seed: int = 0
) -> ExpertDataset:
    """The expert dataset for these settings, collected once and cached as an npz in `cache`."""
    path = Path(cache) / f"{task_name}-e{episodes}-n{noise}-s{seed}.npz"
    if path.is_file():
        return ExpertDataset.load(path)
    data = collect_expert_data(task_name, episodes, noise=noise, seed=seed)
    data.save(path)
    return data
