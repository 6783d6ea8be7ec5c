"""Evaluation of a multi-head policy on every task of a sequence (Continual World protocol).

Per task: `n_stochastic` episodes of the stochastic policy plus `n_deterministic` of the
deterministic one, each from a fresh random initialisation; success if `info["success"]` at any
step. All episodes of one task run in lockstep so the actor is evaluated in batches. Tasks are
spread over worker processes so evaluation does not dominate wall time, and a training run
submits an evaluation and goes on training while the workers run it (`Evaluator.submit`; the
workers run at a lower priority, so they take the cores training leaves idle). Seeds depend
only on (run seed, evaluation index, task, episode), so results do not depend on scheduling or
resume.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ecd_robot.envs import ContinualWorldEnv
from ecd_robot.envs.seeding import episode_seed
from ecd_robot.envs.task_envs import EnvOptions, make_task_env
from ecd_robot.policy import Policy, PolicyMeta, identity_normalisation
from ecd_robot.recording.metaworld import RolloutRecorders
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec


@dataclass(frozen=True)
class EvalJob:
    tasks: tuple[str, ...]  # the policy's heads, in order
    task_index: int  # head to use
    task_name: str
    obs_layout: str
    n_stochastic: int
    n_deterministic: int
    seed: int
    obs_mean: tuple[float, ...] | None = None  # the policy's observation normalisation
    obs_std: tuple[float, ...] | None = None
    record_dir: str | None = None  # each episode to MCAP here (`recording.metaworld`)
    # The index the episodes' seeds are drawn by; None: task_index (each head its own task's
    # episodes). ClonEx's probes set it, so every head meets the same start states.
    seed_index: int | None = None
    env_options: EnvOptions = ()  # how ur5e: tasks' environments are built


@dataclass(frozen=True)
class TaskResult:
    """Success rates and mean return of one task in one evaluation."""

    task_index: int
    task_name: str
    success: float  # stochastic policy: the number every Continual World metric uses
    success_deterministic: float
    episode_return: float


_ENV_CACHE: dict[tuple[str, str, EnvOptions], list[ContinualWorldEnv]] = {}


def _envs_for(name: str, layout: str, count: int, options: EnvOptions = ()) -> list:
    envs = _ENV_CACHE.setdefault((name, layout, options), [])
    while len(envs) < count:
        envs.append(make_task_env(name, seed=0, obs_layout=layout, options=options))
    return envs[:count]


@torch.no_grad()
def run_job(spec: NetworkSpec, actor_state: dict[str, np.ndarray], job: EvalJob) -> TaskResult:
    """Run one task's evaluation episodes with the given actor weights."""
    # Building the network draws its (overwritten) initial weights from torch's global RNG:
    # done in the training process (no workers), that would shift the training's own draws,
    # so the same run would train differently with and without workers.
    with torch.random.fork_rng(devices=[]):
        actor = MultiHeadActor(spec)
    actor.load_state_dict({k: torch.from_numpy(v) for k, v in actor_state.items()})
    if job.obs_mean is None:
        mean, std = identity_normalisation(spec.obs_dim)
    else:
        mean, std = job.obs_mean, job.obs_std
    meta = PolicyMeta(job.tasks, job.obs_layout, spec, mean, std)
    policy = Policy(actor, meta)  # the same sampling and normalisation as every other runner
    n = job.n_stochastic + job.n_deterministic
    envs = _envs_for(job.task_name, job.obs_layout, n, job.env_options)
    seed_index = job.task_index if job.seed_index is None else job.seed_index
    for i, env in enumerate(envs):
        env.reseed(episode_seed(job.seed, 0, seed_index, i))
    obs = np.stack([env.reset() for env in envs])
    stochastic = torch.zeros(n, 1)  # the first n_stochastic rows sample, the rest act on mu
    stochastic[: job.n_stochastic] = 1.0
    generator = torch.Generator().manual_seed(episode_seed(job.seed, 1, seed_index, 0))
    returns = np.zeros(n)
    alive = np.ones(n, dtype=bool)
    recorders = None if job.record_dir is None else RolloutRecorders(job, envs)
    while alive.any():
        actions = policy.act_batch(obs, job.task_index, stochastic, generator)
        for i in np.flatnonzero(alive):
            seen = obs[i].copy()
            step = envs[i].step(actions[i])
            obs[i] = step.obs
            returns[i] += step.reward
            alive[i] = not (step.truncated or step.terminated)
            if recorders is not None:
                recorders.step(i, seen, actions[i], step, done=not alive[i])
    success = np.array([env.episode_success for env in envs], dtype=float)
    ns = job.n_stochastic
    return TaskResult(
        task_index=job.task_index,
        task_name=job.task_name,
        success=float(success[:ns].mean()) if ns else float("nan"),
        success_deterministic=float(success[ns:].mean()) if job.n_deterministic else float("nan"),
        episode_return=float(returns[:ns].mean()) if ns else float(returns.mean()),
    )


# Added to the workers' niceness: an evaluation running beside the training takes only the CPU
# the training leaves (with a core free, none of the training's); alone, it takes every core.
WORKER_NICENESS = 10


def _init_worker() -> None:
    # Workers are single-threaded (two of them share the 2 cores) and leave Ctrl-C to the
    # trainer, which finishes its episode and checkpoints before exiting.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    os.nice(WORKER_NICENESS)


class PendingEvaluation:
    """An evaluation submitted to the workers (or already run, without workers)."""

    def __init__(
        self, futures: list[Future] | None = None, done: list[TaskResult] | None = None
    ) -> None:
        self._futures, self._done = futures, done

    def results(self) -> list[TaskResult]:
        """Every task's result, waiting for the workers where they are not done."""
        if self._done is None:
            self._done = [f.result() for f in self._futures or []]
        return self._done


class Evaluator:
    """Evaluates an actor on every task; owns the worker pool for the run's lifetime."""

    def __init__(
        self,
        tasks: tuple[str, ...],
        obs_layout: str,
        n_stochastic: int,
        n_deterministic: int,
        workers: int,
        env_options: EnvOptions = (),
    ) -> None:
        self.tasks = tasks
        self.env_options = env_options
        self.obs_layout = obs_layout
        self.n_stochastic = n_stochastic
        self.n_deterministic = n_deterministic
        self.workers = workers
        self._pool: Executor | None = None

    def _executor(self) -> Executor:
        if self._pool is None:
            ctx = multiprocessing.get_context("spawn")
            self._pool = ProcessPoolExecutor(
                max_workers=self.workers, mp_context=ctx, initializer=_init_worker
            )
        return self._pool

    def evaluate(
        self,
        actor: MultiHeadActor,
        seed: int,
        task_indices: list[int] | None = None,
        meta: PolicyMeta | None = None,
        record_dir: Path | None = None,
    ) -> list[TaskResult]:
        """Evaluate the heads of `task_indices` (default: all) on their tasks.

        `meta` supplies a loaded policy's observation normalisation (training uses none);
        `record_dir` records every episode to MCAP (rendered frames included: slow).
        """
        return self.submit(actor, seed, task_indices, meta, record_dir).results()

    def submit(
        self,
        actor: MultiHeadActor,
        seed: int,
        task_indices: list[int] | None = None,
        meta: PolicyMeta | None = None,
        record_dir: Path | None = None,
    ) -> PendingEvaluation:
        """`evaluate`, returning at once: the workers evaluate a copy of the actor's weights as
        they are now, while the caller goes on (without workers it runs here, to the end)."""
        indices = list(range(len(self.tasks))) if task_indices is None else task_indices
        state = {k: v.detach().cpu().numpy().copy() for k, v in actor.state_dict().items()}
        norm = (meta.obs_mean, meta.obs_std) if meta is not None else (None, None)
        jobs = [
            EvalJob(
                self.tasks,
                i,
                self.tasks[i],
                self.obs_layout,
                self.n_stochastic,
                self.n_deterministic,
                seed,
                *norm,
                None if record_dir is None else str(record_dir),
                env_options=self.env_options,
            )
            for i in indices
        ]
        if self.workers == 0:
            return PendingEvaluation(done=[run_job(actor.spec, state, job) for job in jobs])
        pool = self._executor()
        return PendingEvaluation([pool.submit(run_job, actor.spec, state, job) for job in jobs])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None
