"""One Meta-World v3 task with Continual World semantics.

Continual World (random_init_all + TimeLimit(200) + SuccessCounter): a fresh random object/goal
configuration at every reset, drawn from a seeded generator; episodes end only by the time limit
(a truncation, so the learner bootstraps through it); success if `info["success"]` at any step;
the goal is observable.
"""

from __future__ import annotations

import copy
import pickle
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from ecd_robot.envs.sequences import validate_task_name
from ecd_robot.errors import ConfigError

# The 12-D Continual World layout as positional slices of the v3 39-D observation:
# end-effector xyz, object-1 xyz, object-2 xyz (zeros when absent), goal xyz.
OBS12_INDICES = np.array([0, 1, 2, 4, 5, 6, 11, 12, 13, 36, 37, 38])
OBS_LAYOUTS: dict[str, int] = {"cw12": 12, "full39": 39}
ACTION_DIM = 4
EPISODE_STEPS = 200


def observation_dim(layout: str) -> int:
    """Width of the observation for a layout name."""
    if layout not in OBS_LAYOUTS:
        raise ConfigError(f"unknown observation layout {layout!r}; valid: {', '.join(OBS_LAYOUTS)}")
    return OBS_LAYOUTS[layout]


def project_observation(obs39: np.ndarray, layout: str) -> np.ndarray:
    """Project a raw 39-D Meta-World v3 observation onto a layout, as float32."""
    if obs39.shape[-1] != 39:
        raise ConfigError(f"expected a 39-D Meta-World observation, got shape {obs39.shape}")
    out = obs39[..., OBS12_INDICES] if layout == "cw12" else obs39
    return np.asarray(out, dtype=np.float32)


def checked_action(action: np.ndarray) -> np.ndarray:
    """A 4-D action of finite numbers, clipped to [-1, 1]; anything else refused by name (every
    task environment's `step` takes its action through here)."""
    action = np.asarray(action, dtype=np.float64).reshape(-1)
    if action.shape != (ACTION_DIM,):
        raise ConfigError(f"action must have {ACTION_DIM} entries, got shape {action.shape}")
    if not np.all(np.isfinite(action)):
        raise ConfigError(f"action contains NaN or inf: {action}")
    return np.clip(action, -1.0, 1.0)


@dataclass(frozen=True)
class Step:
    """What one environment step returns."""

    obs: np.ndarray
    reward: float
    terminated: bool
    truncated: bool
    success: bool


# Model fields a Meta-World reset may move (goal sites, bodies of articulated objects).
_RESET_MODEL_FIELDS = ("body_pos", "body_quat", "site_pos", "site_quat", "geom_pos", "geom_quat")
_PLAIN_TYPES = (np.ndarray, np.generic, bool, int, float)


@dataclass(frozen=True)
class EpisodeStart:
    """Everything a reset leaves behind: physics, the model fields it moves, the task's own
    Python state (goal, initial object and hand positions the reward reads)."""

    physics: np.ndarray
    model_fields: dict[str, np.ndarray]
    attributes: dict[str, Any]


class ContinualWorldEnv:
    """A single Meta-World v3 task: seeded random resets, 200-step episodes, any-step success."""

    def __init__(
        self,
        task_name: str,
        seed: int,
        obs_layout: str = "cw12",
        episode_steps: int = EPISODE_STEPS,
    ) -> None:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
        from metaworld.types import Task

        validate_task_name(task_name)
        self.task_name = task_name
        self.obs_layout = obs_layout
        self.obs_dim = observation_dim(obs_layout)
        self.action_dim = ACTION_DIM
        self.episode_steps = episode_steps
        env_cls = ALL_V3_ENVIRONMENTS[task_name]
        self._env = env_cls()
        self._env.max_path_length = episode_steps
        # set_task is Meta-World's only public way to make an env usable; the payload is ours,
        # built in memory. Afterwards unfreeze the random vector so every reset samples afresh,
        # from the env's own seeded generator rather than the global numpy one.
        self._env.seed(seed)
        space = self._env._random_reset_space
        first = self._env.np_random.uniform(space.low, space.high, size=space.low.size)
        payload = {"env_cls": env_cls, "rand_vec": first, "partially_observable": False}
        self._env.set_task(Task(env_name=task_name, data=pickle.dumps(payload)))
        self._env._freeze_rand_vec = False
        self._env.seeded_rand_vec = True
        self._steps = 0
        self._success = False
        self._needs_reset = True
        self._data_arrays: list[np.ndarray] | None = None  # filled by the first snapshot()

    @property
    def raw(self) -> Any:
        """The underlying Meta-World environment (for rendering and state setting)."""
        return self._env

    @property
    def steps(self) -> int:
        """Steps taken in the current episode."""
        return self._steps

    @property
    def episode_success(self) -> bool:
        """Whether `info["success"]` was true at any step of the current episode."""
        return self._success

    def reset(self) -> np.ndarray:
        """Start an episode with a fresh random object/goal configuration."""
        obs, _ = self._env.reset()
        self._steps = 0
        self._success = False
        self._needs_reset = False
        return project_observation(obs, self.obs_layout)

    def step(self, action: np.ndarray) -> Step:
        """Apply a 4-D action in [-1, 1]; truncates at the episode limit."""
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended")
        obs, reward, terminated, _, info = self._env.step(checked_action(action))
        self._steps += 1
        self._success = self._success or bool(info["success"])
        truncated = self._steps >= self.episode_steps
        self._needs_reset = truncated or bool(terminated)
        return Step(
            obs=project_observation(obs, self.obs_layout),
            reward=float(reward),
            terminated=bool(terminated),
            truncated=truncated,
            success=bool(info["success"]),
        )

    def snapshot(self) -> EpisodeStart:
        """Save the episode start the last reset() made, to restore() it without a reset.

        A Meta-World reset runs ~100 physics steps (it walks the hand to its start); restoring
        costs a copy. Only valid right after reset(), before any step.
        """
        if self._steps != 0 or self._needs_reset:
            raise RuntimeError("snapshot() saves an episode start: call it right after reset()")
        model, data = self._env.model, self._env.data
        kind = mujoco.mjtState.mjSTATE_INTEGRATION
        physics = np.empty(mujoco.mj_stateSize(model, kind))
        mujoco.mj_getState(model, data, physics, kind)
        fields = {name: getattr(model, name).copy() for name in _RESET_MODEL_FIELDS}
        # Some tasks keep views into the simulator's arrays (e.g. init_left_pad =
        # get_body_com(...)), which then move with the simulation. Those stay live views.
        attributes = {
            name: copy.copy(value)
            for name, value in vars(self._env).items()
            if isinstance(value, _PLAIN_TYPES) and not self._views_simulator(value)
        }
        return EpisodeStart(physics, fields, attributes)

    def _views_simulator(self, value: Any) -> bool:
        if not isinstance(value, np.ndarray) or value.base is None:
            return False
        if self._data_arrays is None:
            data = self._env.data
            self._data_arrays = [
                a
                for a in (getattr(data, k, None) for k in dir(data) if not k.startswith("_"))
                if isinstance(a, np.ndarray) and a.size
            ]
        return any(np.may_share_memory(value, array) for array in self._data_arrays)

    def restore(self, start: EpisodeStart) -> None:
        """Begin an episode exactly where the reset that `start` saved left off."""
        model, data = self._env.model, self._env.data
        for name, value in start.model_fields.items():
            getattr(model, name)[:] = value
        kind = mujoco.mjtState.mjSTATE_INTEGRATION
        mujoco.mj_setState(model, data, start.physics, kind)
        mujoco.mj_forward(model, data)  # positions, sites, contacts for the observation
        mujoco.mj_setState(model, data, start.physics, kind)  # forward moved the warm start
        for name, value in start.attributes.items():
            setattr(self._env, name, copy.copy(value))
        self._steps = 0
        self._success = False
        self._needs_reset = False

    def end_episode(self) -> None:
        """Force the episode to end (Continual World cuts the boundary episode at a task switch)."""
        self._needs_reset = True

    def reseed(self, seed: int) -> None:
        """Reseed the reset generator (evaluation seeds every episode on its own)."""
        self._env.seed(seed)

    def rng_state(self) -> dict[str, Any]:
        """The reset generator's state, JSON-serialisable, for checkpoints."""
        return self._env.np_random.bit_generator.state

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Restore the reset generator saved by `rng_state`."""
        self._env.np_random.bit_generator.state = state

    def close(self) -> None:
        self._env.close()
