"""The training loop users run, end to end, against the rate its parts allow (issue 18).

For each update backend (`--backends`, in one process, so drifting load hits them alike), after
a 100-step warm-up run (where a compiled backend compiles; `warm_up_s`), a real `Trainer` runs
one SAC task (`--task`, `--steps` env steps, updates from `--update-after` on,
50 updates every 50 steps as Continual World) with its evaluation and task-end work timed apart.
In the same process, after the run, the parts are timed on the trainer's own objects:
- an update: the method's batch + `SAC.update`, averaged over `--probe` updates;
- an env step: `ContinualWorldEnv.step` with the policy's action (`SAC.act`), as the loop takes it.

Prints one JSON line per backend:
- loop_steps_per_s: env steps / the loop's time (wall time less evaluation and task-end work);
- bound_steps_per_s: the steps / (steps x env step + updates x update), the rate if the loop
  cost nothing but its parts (issue 18's target: loop >= 0.85 of it, `ratio`);
- eval_stall_default: at the default schedule (evaluate all of CW10's 10 tasks x 11 episodes
  every 20,000 steps, checkpoint every 100,000 and at the task's end, 1M steps per task), the
  share of wall time the trainer waits for evaluations (target <= 0.10). Evaluations run beside
  the training: the trainer waits only to submit one, and for the whole of those a checkpoint
  collects at once (5 periodic and the task's end, of 50 per task). From this run's loop rate,
  its mean submit time and a synchronous evaluation's time per episode (timed after the run);
  eval_stall_default_sync is the same schedule waited for in full, as before evaluations
  overlapped. The run itself evaluates every tenth of its steps, each beside the training but
  the last, which its task end collects (eval_blocked_s: its own waits).

Usage: python bench/train_loop.py [--steps 3000] [--update-after 1000]
       [--backends autograd,compiled]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


from ecd_robot.config import TrainConfig
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.envs.metaworld_env import ContinualWorldEnv

DEFAULT_EVAL_EVERY, CW10_TASKS, EPISODES_PER_EVAL = 20_000, 10, 11
# Of the default schedule's 50 evaluations per 1M-step task, those a checkpoint collects at
# once: the 5 at the 100,000-step checkpoints and the task's last.
DEFAULT_EVALS_PER_TASK, DEFAULT_EVALS_WAITED_FOR = 50, 6


class Stopwatch:
    """Wraps a bound method and keeps the (start, end) of every call."""

    def __init__(self, method) -> None:
        self.method, self.intervals = method, []

    def __call__(self, *args, **kwargs):
        started = time.perf_counter()
        try:
            return self.method(*args, **kwargs)
        finally:
            self.intervals.append((started, time.perf_counter()))

    @property
    def durations(self) -> list[float]:
        return [end - start for start, end in self.intervals]

    @property
    def seconds(self) -> float:
        return sum(self.durations)

    def seconds_inside(self, outer: Stopwatch) -> float:
        """Seconds of this stopwatch's calls made during `outer`'s calls (nested ones)."""
        return sum(
            max(0.0, min(end, o_end) - max(start, o_start))
            for start, end in self.intervals
            for o_start, o_end in outer.intervals
        )


def warm_up(config: TrainConfig, path: Path) -> float:
    """A throwaway run of one update period first: a compiled backend compiles there (once per
    process and shape; ~20 s on a quiet 2-core machine, more under load), as it would once at
    the start of a long run, so the measured loop is the steady state. Returns its seconds."""
    short = dataclasses.replace(config, steps_per_task=100, eval_every=10_000)
    short.sac = dataclasses.replace(config.sac, start_steps=50, update_after=50)
    started = time.perf_counter()
    Trainer(short, RunDir.create(path, short, resolve_sequence(short.sequence))).run()
    return time.perf_counter() - started


def probe_update_s(trainer: Trainer, count: int) -> float:
    trainer.state.task_index = 0  # the run ended past its last task; its buffer is still full
    trainer._update(5)  # warm (a compiled backend has compiled already, during the run)
    started = time.perf_counter()
    trainer._update(count)
    return (time.perf_counter() - started) / count


def probe_env_step_s(trainer: Trainer, steps: int) -> float:
    env = ContinualWorldEnv(trainer.tasks[0], seed=1, obs_layout=trainer.config.obs_layout)
    obs = env.reset()
    started = time.perf_counter()
    for _ in range(steps):
        step = env.step(trainer.sac.act(obs, 0))
        obs = env.reset() if step.truncated or step.terminated else step.obs
    return (time.perf_counter() - started) / steps


def measure(backend: str, args: argparse.Namespace, root: Path) -> dict:
    config = TrainConfig.from_dict({
        "sequence": args.task, "method": "finetune", "seed": 0,
        "steps_per_task": args.steps, "eval_every": args.steps // 10, "eval_episodes": 3,
        "eval_deterministic_episodes": 1, "checkpoint_every": 10 * args.steps,
        "sac": {"update_backend": backend, "start_steps": args.update_after,
                "update_after": args.update_after},
    })  # fmt: skip
    config.validate()
    compile_s = warm_up(config, root / f"{backend}-warm-up")
    run = RunDir.create(root / backend, config, resolve_sequence(config.sequence))
    trainer = Trainer(config, run)
    submit = trainer.evaluator.submit = Stopwatch(trainer.evaluator.submit)
    collect = trainer._collect_evaluation = Stopwatch(trainer._collect_evaluation)
    task_end = trainer._finish_task = Stopwatch(trainer._finish_task)
    started = time.perf_counter()
    trainer.run()
    wall = time.perf_counter() - started
    blocked_s = submit.seconds + collect.seconds  # the trainer waiting on evaluations
    # The loop: the run less its waits on evaluations and its task-end work (whose checkpoint
    # collects the last evaluation: counted once, in blocked_s).
    loop_s = wall - blocked_s - (task_end.seconds - collect.seconds_inside(task_end))
    updates = trainer.state.updates  # before the probes add theirs
    update_s = probe_update_s(trainer, args.probe)
    env_step_s = probe_env_step_s(trainer, args.probe)
    bound_s = args.steps * env_step_s + updates * update_s
    evaluations, mean_submit_s = len(submit.durations), submit.seconds / len(submit.durations)
    # A synchronous evaluation's cost per episode (the run closed its workers: the first of two
    # starts new ones, which a run pays once; the second is timed).
    episodes = config.eval_episodes + config.eval_deterministic_episodes
    trainer.evaluator.evaluate(trainer.sac.actor, seed=1)
    timed = time.perf_counter()
    trainer.evaluator.evaluate(trainer.sac.actor, seed=2)
    eval_episode_s = (time.perf_counter() - timed) / episodes
    trainer.evaluator.close()
    full_eval_s = CW10_TASKS * EPISODES_PER_EVAL * eval_episode_s
    default_loop_s = DEFAULT_EVALS_PER_TASK * DEFAULT_EVAL_EVERY * loop_s / args.steps
    default_blocked_s = (
        DEFAULT_EVALS_WAITED_FOR * full_eval_s
        + (DEFAULT_EVALS_PER_TASK - DEFAULT_EVALS_WAITED_FOR) * mean_submit_s
    )
    sync_blocked_s = DEFAULT_EVALS_PER_TASK * full_eval_s
    return {
        "bench": "train_loop", "backend": backend, "task": args.task, "steps": args.steps,
        "warm_up_s": round(compile_s, 1),
        "updates": updates, "wall_s": round(wall, 1), "evaluations": evaluations,
        "eval_blocked_s": round(blocked_s, 2), "task_end_s": round(task_end.seconds, 1),
        "loop_steps_per_s": round(args.steps / loop_s, 1),
        "update_ms": round(1000 * update_s, 2), "env_step_ms": round(1000 * env_step_s, 3),
        "bound_steps_per_s": round(args.steps / bound_s, 1),
        "ratio": round(bound_s / loop_s, 3), "target_ratio": 0.85,
        "eval_episode_s": round(eval_episode_s, 2),
        "eval_stall_default": round(default_blocked_s / (default_blocked_s + default_loop_s), 3),
        "eval_stall_default_sync": round(sync_blocked_s / (sync_blocked_s + default_loop_s), 3),
        "eval_workers": config.eval_workers,
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="single:push-v3")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--update-after", type=int, default=1000)
    parser.add_argument("--probe", type=int, default=300, help="updates and env steps timed")
    parser.add_argument("--backends", default="autograd,compiled")
    args = parser.parse_args()
    if args.steps % 50 or args.update_after % 50:
        parser.error("--steps and --update-after must be multiples of 50 (the update period)")
    with tempfile.TemporaryDirectory() as root:
        for backend in args.backends.split(","):
            print(json.dumps(measure(backend, args, Path(root))), flush=True)


if __name__ == "__main__":
    main()
