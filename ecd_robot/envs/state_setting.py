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
ROUNDS, ROUND_STEPS = 4, 50  # at most, per hand move: aim, let the hand settle, re-aim
HAND_SETTLED_M_S = 2e-3  # a hand slower than this has settled under its mocap
HAND_TOLERANCE_M = 1e-4  # per coordinate: the hand is where it was sent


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
        self._hand_offset = self._measure_hand_offset()

    def _measure_hand_offset(self) -> np.ndarray:
        """The mocap's offset from a settled hand, measured once (the first reset's hand sent to
        where it is), so every later move starts with its aim corrected and the realisation of
        a state does not depend on the ones before it."""
        self.env.restore(self._pool_starts[0])
        offset = self._move_hand(self._pool_obs[0, HAND].astype(np.float64), np.zeros(3))
        self.env.restore(self._pool_starts[0])
        return offset

    def _observe(self, kinematics_only: bool = False) -> np.ndarray:
        """The 12-D observation of the current qpos: hand, the two object slots, goal.

        Read from the task's own position getters, as its observation does (which also turns
        each object's rotation matrix into a quaternion, the 12-D layout drops, at 4x the
        cost). `kinematics_only` recomputes positions alone (a finite-difference probe)."""
        if kinematics_only:
            mujoco.mj_kinematics(self.model, self.data)
        else:
            mujoco.mj_forward(self.model, self.data)
        positions = self.raw._get_pos_objects()  # one object's 3 or two objects' 6
        objects = np.zeros(6)
        objects[: len(positions)] = positions
        return np.concatenate([self.raw.get_endeff_pos(), objects, self.raw._target_pos])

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
        base = self._observe(kinematics_only=True)[OBJECTS]
        jac = np.zeros((6, len(self.dofs)))
        for k, adr in enumerate(self.dofs):
            saved = qpos[adr]
            qpos[adr] = saved + 1e-4
            jac[:, k] = (self._observe(kinematics_only=True)[OBJECTS] - base) / 1e-4
            qpos[adr] = saved
        self._observe()
        return jac

    def _fixed_directions(self) -> np.ndarray:
        """I - J J+: the part of an object gap the joints cannot remove, to first order."""
        if len(self.dofs) == 0:
            return np.eye(6)
        jac = self._object_jacobian()
        return np.eye(6) - jac @ np.linalg.pinv(jac, rcond=1e-3)

    def _move_hand(self, target: np.ndarray, offset: np.ndarray) -> np.ndarray:
        """Drive the hand to `target` through the mocap, as Meta-World's hand reset does, with
        contacts off and the objects held where they are: a wall or an object between the
        reset's hand and the target no longer stops it (push-wall's hand ended a median 16 mm
        off). Returns the mocap's final offset from the hand's target.

        The hand body settles a few mm off the mocap (the weld is soft and carries the arm), so
        the mocap is aimed at the target plus `offset` (the setter's measured one) and
        re-aimed by the error left. A round ends once the hand has settled (or after
        `ROUND_STEPS`); the move ends when a settled hand is within `HAND_TOLERANCE_M`, a
        median ~100 physics steps where a fixed four rounds of 50 took 200
        (`bench/state_realisation.py`)."""
        mocap = self.model.body_mocapid[self.data.body("mocap").id]
        objects_qpos = self.data.qpos[ARM_QPOS:].copy()
        flags = self.model.opt.disableflags
        self.model.opt.disableflags = flags | mujoco.mjtDisableBit.mjDSBL_CONTACT
        settled_step = HAND_SETTLED_M_S * self.model.opt.timestep * self.raw.frame_skip
        try:
            aim = target + offset
            hand = self.raw.get_endeff_pos().copy()
            steps_in_round = 0
            for _ in range(ROUNDS * ROUND_STEPS):
                self.data.mocap_pos[mocap][:] = aim
                self.data.mocap_quat[mocap][:] = np.array([1, 0, 1, 0])
                self.raw.do_simulation([-1, 1], self.raw.frame_skip)
                self.data.qpos[ARM_QPOS:] = objects_qpos
                self.data.qvel[ARM_QPOS:] = 0.0
                previous, hand = hand, self.raw.get_endeff_pos().copy()
                settled = float(np.linalg.norm(hand - previous)) < settled_step
                steps_in_round += 1
                if settled or steps_in_round == ROUND_STEPS:
                    error = target - hand
                    if settled and np.abs(error).max() < HAND_TOLERANCE_M:
                        break
                    aim, steps_in_round = aim + error, 0
        finally:
            self.model.opt.disableflags = flags
        mujoco.mj_forward(self.model, self.data)
        return aim - target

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
        self._move_hand(target[HAND], self._hand_offset)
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
