"""Putting a Meta-World task into a given 12-D observation, to complete distilled (s, a) pairs
into MDP tuples (paper Algorithm 1, line 9).

Generic over tasks, in three stages:
1. restore, from a pool of the task's own resets (saved whole by `ContinualWorldEnv.snapshot`),
   the one that leaves the least error the object joints cannot remove: the goal's distance
   (nothing moves a goal) plus the object positions' gap off the directions the reset's joints
   move them, to first order (a free object's slot drops out; a hinged knob keeps the gap off
   its arc). This places goals and object bases, including the bodies of articulated objects,
   exactly as the task's own reset does. (Nearest on the raw object positions, as before
   2026-12-21, matched a faucet's knob at its reset angle instead of its base: a median 66 mm
   off on the task's own states; `bench/state_realisation.py`.)
2. move the hand there through the mocap, as Meta-World's own hand reset does;
3. solve for the object joints (free-joint translations, hinges, slides) by damped Gauss-Newton
   on the reported object positions.
What remains is the realisation error: a state that cannot be realised (e.g. a faucet knob away
from its base) falls back to the nearest realisable one, and is counted.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ecd_robot.envs.metaworld_env import OBS12_INDICES, ContinualWorldEnv, EpisodeStart, Step
from ecd_robot.errors import ConfigError

ARM_QPOS = 9  # Sawyer arm (7) and gripper fingers (2) come first in every Meta-World model
HAND, OBJECTS, GOAL = slice(0, 3), slice(3, 9), slice(9, 12)
CANDIDATES = 8  # resets tried per realisation: half by the first-order error, half by the goal


@dataclass(frozen=True)
class Realised:
    obs: np.ndarray  # the 12-D observation actually reached
    error: float  # Euclidean distance to the requested one, in metres


def _object_dofs(model: mujoco.MjModel) -> np.ndarray:
    """qpos addresses of object joints: free-joint translations, hinges and slides."""
    addresses: list[int] = []
    for j in range(model.njnt):
        adr = int(model.jnt_qposadr[j])
        if adr < ARM_QPOS:
            continue
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            addresses += [adr, adr + 1, adr + 2]
        elif model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE):
            addresses.append(adr)
    return np.asarray(addresses, dtype=np.int64)


class StateSetter:
    """Realises 12-D Continual World observations in one task's environment."""

    def __init__(self, task_name: str, seed: int = 0, pool_size: int = 300) -> None:
        self.env = ContinualWorldEnv(task_name, seed=seed, obs_layout="full39")
        self.raw = self.env.raw
        self.model, self.data = self.raw.model, self.raw.data
        self.dofs = _object_dofs(self.model)
        # Hinges and slides move objects along arcs and lines, which the first-order choice of
        # a reset can misjudge; free objects it judges exactly (their slots drop out).
        self._articulated = any(
            self.model.jnt_type[j] in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
            for j in range(self.model.njnt)
            if int(self.model.jnt_qposadr[j]) >= ARM_QPOS
        )
        self._pool_starts, self._pool_obs, self._pool_fixed = self._reset_pool(pool_size)

    def _observe(self) -> np.ndarray:
        mujoco.mj_forward(self.model, self.data)
        current = self.raw._get_curr_obs_combined_no_goal()
        return np.concatenate([current[0:3], current[4:7], current[11:14], self.raw._target_pos])

    def _reset_pool(self, size: int) -> tuple[list[EpisodeStart], np.ndarray, np.ndarray]:
        """The resets (kept whole, so realising a state restores one instead of re-running the
        task's reset), their 12-D observations, and for each the projector onto the object
        directions its joints cannot move."""
        starts, observations, fixed = [], [], []
        for _ in range(size):
            obs = self.env.reset()
            starts.append(self.env.snapshot())
            observations.append(obs[OBS12_INDICES])
            fixed.append(self._fixed_directions())
        return starts, np.stack(observations), np.stack(fixed)

    def _object_jacobian(self) -> np.ndarray:
        """d(object positions)/d(object joints) here, by finite differences (6 x joints)."""
        qpos = self.data.qpos
        base = self._observe()[OBJECTS]
        jac = np.zeros((6, len(self.dofs)))
        for k, adr in enumerate(self.dofs):
            saved = qpos[adr]
            qpos[adr] = saved + 1e-4
            jac[:, k] = (self._observe()[OBJECTS] - base) / 1e-4
            qpos[adr] = saved
        self._observe()
        return jac

    def _fixed_directions(self) -> np.ndarray:
        """I - J J+: the part of an object gap the joints cannot remove, to first order."""
        if len(self.dofs) == 0:
            return np.eye(6)
        jac = self._object_jacobian()
        return np.eye(6) - jac @ np.linalg.pinv(jac, rcond=1e-3)

    def _move_hand(self, target: np.ndarray, rounds: int = 4) -> None:
        """Drive the hand to `target` through the mocap, as Meta-World's hand reset does, with
        contacts off and the objects held where they are: a wall or an object between the
        reset's hand and the target no longer stops it (push-wall's hand ended a median 16 mm
        off)."""
        mocap = self.model.body_mocapid[self.data.body("mocap").id]
        objects_qpos = self.data.qpos[ARM_QPOS:].copy()
        flags = self.model.opt.disableflags
        self.model.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONTACT
        try:
            aim = target.copy()
            for _ in range(rounds):  # the hand body sits slightly off the mocap: re-aim each round
                for _ in range(50):
                    self.data.mocap_pos[mocap][:] = aim
                    self.data.mocap_quat[mocap][:] = np.array([1, 0, 1, 0])
                    self.raw.do_simulation([-1, 1], self.raw.frame_skip)
                    self.data.qpos[ARM_QPOS:] = objects_qpos
                    self.data.qvel[ARM_QPOS:] = 0.0
                aim = aim + (target - self.raw.get_endeff_pos())
        finally:
            self.model.opt.disableflags = flags
        mujoco.mj_forward(self.model, self.data)

    def _solve_objects(self, target: np.ndarray, iterations: int = 8) -> None:
        if len(self.dofs) == 0:
            return
        self.data.qvel[ARM_QPOS:] = 0.0
        for _ in range(iterations):
            residual = self._observe()[OBJECTS] - target[OBJECTS]
            if np.linalg.norm(residual) < 1e-5:
                break
            jac = self._object_jacobian()
            damping = 1e-6 * np.eye(len(self.dofs))
            step = np.linalg.solve(jac.T @ jac + damping, jac.T @ residual)
            # Not clipped to the joints' ranges: MuJoCo's limits are soft, and the task's own
            # episodes pass them (a pressed handle goes 0.17 down a slide limited to 0.1).
            self.data.qpos[self.dofs] -= step
        mujoco.mj_forward(self.model, self.data)

    def realise(self, target: np.ndarray) -> Realised:
        """Set the env as close as it gets to the 12-D observation `target`."""
        target = np.asarray(target, dtype=np.float64).reshape(-1)
        if target.shape != (12,) or not np.all(np.isfinite(target)):
            raise ConfigError(f"state setting needs a finite 12-D observation, got {target.shape}")
        # Candidates: the resets leaving the least error the joints cannot remove, to first
        # order, and the resets with the nearest goals (exact: nothing moves a goal; the first
        # order misjudges a knob's wide arc). Of those, the one whose objects and goal come
        # nearest once the joints are solved (cheap: no hand move). The hand is placed after.
        gap = self._pool_obs[:, OBJECTS] - target[OBJECTS]
        objects = np.einsum("nij,nj->ni", self._pool_fixed, gap)
        goal = self._pool_obs[:, GOAL] - target[GOAL]
        goal_distance = np.sum(goal**2, axis=1)
        distance = np.sum(objects**2, axis=1) + goal_distance
        half = CANDIDATES // 2
        candidates = np.unique(
            np.concatenate([np.argsort(distance)[:half], np.argsort(goal_distance)[:half]])
        )
        best, best_error = int(np.argmin(distance)), np.inf
        for index in candidates if self._articulated else [best]:
            self.env.restore(self._pool_starts[int(index)])
            self._solve_objects(target)
            error = float(np.linalg.norm(self._observe()[3:] - target[3:]))
            if error < best_error:
                best, best_error = int(index), error
        self.env.restore(self._pool_starts[best])
        self._move_hand(target[HAND])
        self._solve_objects(target)
        self.raw._prev_obs = self.raw._get_curr_obs_combined_no_goal()  # frame stack = now
        reached = self._observe()
        return Realised(reached.astype(np.float32), float(np.linalg.norm(reached - target)))

    def step(self, action: np.ndarray) -> Step:
        """Step from the realised state; the observation is projected to 12-D."""
        step = self.env.step(action)
        return Step(
            step.obs[OBS12_INDICES], step.reward, step.terminated, step.truncated, step.success
        )


@dataclass
class CompletedTuples:
    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    reward: np.ndarray
    done: np.ndarray
    error: np.ndarray  # per-sample realisation error (m)
    fallbacks: int  # samples whose error exceeded the tolerance


def complete_tuples(
    task_name: str,
    states: np.ndarray,
    actions: np.ndarray,
    seed: int = 0,
    tolerance: float = 0.01,
    pool_size: int = 300,
) -> CompletedTuples:
    """For each distilled (s_d, a_d): realise s_d, step a_d, record (s, a, s', r, d)."""
    states = np.asarray(states, dtype=np.float32)
    actions = np.asarray(actions, dtype=np.float32)
    if states.ndim != 2 or states.shape[1] != 12:
        raise ConfigError(f"tuple completion works on 12-D (cw12) states, got shape {states.shape}")
    if actions.shape != (len(states), 4):
        raise ConfigError(f"expected {len(states)} 4-D actions, got shape {actions.shape}")
    setter = StateSetter(task_name, seed=seed, pool_size=pool_size)
    rows: dict[str, list] = {k: [] for k in ("obs", "next_obs", "reward", "done", "error")}
    for s_d, a_d in zip(states, actions, strict=True):
        realised = setter.realise(s_d)
        step = setter.step(a_d)
        rows["obs"].append(realised.obs)
        rows["next_obs"].append(step.obs)
        rows["reward"].append(step.reward)
        rows["done"].append(float(step.terminated))
        rows["error"].append(realised.error)
    error = np.asarray(rows["error"], dtype=np.float32)
    return CompletedTuples(
        obs=np.stack(rows["obs"]).astype(np.float32),
        action=actions,
        next_obs=np.stack(rows["next_obs"]).astype(np.float32),
        reward=np.asarray(rows["reward"], dtype=np.float32),
        done=np.asarray(rows["done"], dtype=np.float32),
        error=error,
        fallbacks=int((error > tolerance).sum()),
    )
