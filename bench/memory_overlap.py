"""Where a continual RL run's memory of its first task lies: on that task's states, and how near
the second task's (issue 18, item 3: does a memory whose KL holds the shared trunk on states that
the next task visits cost that task's learning?).

For each RUN (a two-task sequence, finished, its run directory still holding its memories and
checkpoints): the memory of task 0 (`memories/task-00-*.npz`, the states the KL replays) against
- task 0's real states: the buffer kept at the end of task 0's learning
  (`checkpoints/first-task-learned/buffer.npz`, the run's own or, for a branched run, its
  trunk's), less two whole episodes held out (`--held-out-episodes`: states of a new episode,
  not neighbours in time of the states they are compared with);
- task 1's real states: the run's last buffer (`checkpoints/latest/buffer.npz`), its task-1 rows.
The baselines are real task-0 states: the held-out episodes for the distance to task 0, and 1000
states drawn from the whole task-0 buffer (what a random memory such as pd's keeps) for the
distance to task 1. Distances are Euclidean in the 12-D observation scaled per
dimension by the standard deviation of both tasks' states together (hand, objects and goal count
alike), to the nearest state. "off" = farther from task 0's states than 99% of the held-out
ones; "near task 1" = nearer to task 1's states than 90% of the drawn ones (0.1 for a random
memory, by construction).

Prints one JSON line per run.

Usage: python bench/memory_overlap.py RUN [RUN ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from memory_distance import nearest

from ecd_robot.config import code_commit


def buffer_states(path: Path, task: int, at_least: int) -> np.ndarray:
    if not path.is_file():
        raise SystemExit(f"no buffer at {path}: the run's checkpoints are needed")
    with np.load(path, allow_pickle=False) as data:
        size = int(data["size"])
        obs, tasks = data["obs"][:size], data["task"][:size]
    states = obs[tasks == task].astype(float)
    if len(states) <= at_least:
        raise SystemExit(f"{path} holds {len(states)} states of task {task}: too few")
    return states


def first_task_buffer(run: Path) -> Path:
    """The run's own kept first task, else its trunk's (a branched run names it)."""
    own = run / "checkpoints" / "first-task-learned" / "buffer.npz"
    if own.is_file():
        return own
    summary = json.loads((run / "summary.json").read_text())
    for entry in summary.get("resumes", []):
        if entry.get("branched_from"):
            return (
                Path(entry["branched_from"]) / "checkpoints" / "first-task-learned" / "buffer.npz"
            )
    raise SystemExit(f"{run} kept no first task and did not branch: no task-0 states")


def summary(values: np.ndarray) -> dict[str, float]:
    return {q: round(float(np.percentile(values, p)), 3) for q, p in (("p10", 10), ("median", 50))}


def overlap(
    run: Path, rng: np.random.Generator, held_out_episodes: int = 2, episode_steps: int = 500
) -> dict:
    record = json.loads((run / "config.json").read_text())
    tasks = record["tasks"]
    if len(tasks) != 2:
        raise SystemExit(f"{run}: {len(tasks)} tasks; this measures two-task sequences")
    memory_path = run / "memories" / f"task-00-{tasks[0]}.npz"
    if not memory_path.is_file():
        raise SystemExit(f"{run} has no memory of {tasks[0]} ({memory_path})")
    with np.load(memory_path, allow_pickle=False) as data:
        memory = data["obs"].astype(float)
    first = buffer_states(first_task_buffer(run), 0, held_out_episodes * episode_steps)
    second = buffer_states(run / "checkpoints" / "latest" / "buffer.npz", 1, 0)
    # The buffer is in insertion order, so whole episodes are blocks of episode_steps rows.
    pick = np.zeros(len(first), bool)
    for episode in rng.choice(len(first) // episode_steps, held_out_episodes, replace=False):
        pick[episode * episode_steps : (episode + 1) * episode_steps] = True
    held_out, reference = first[pick], first[~pick]
    scale = np.maximum(np.concatenate([first, second]).std(axis=0), 1e-6)
    to_first = {n: nearest(x / scale, reference / scale) for n, x in
                (("memory", memory), ("held_out", held_out))}  # fmt: skip
    drawn = first[rng.choice(len(first), min(1000, len(first)), replace=False)]
    to_second = {n: nearest(x / scale, second / scale) for n, x in
                 (("memory", memory), ("task0_drawn", drawn))}  # fmt: skip
    off = np.percentile(to_first["held_out"], 99)
    near = np.percentile(to_second["task0_drawn"], 10)
    return {
        "bench": "memory_overlap", "run": str(run), "method": record["config"]["method"],
        "seed": record["config"]["seed"], "tasks": tasks, "memory": len(memory),
        "task0_states": len(reference), "task1_states": len(second),
        "to_task0": {n: summary(d) for n, d in to_first.items()},
        "to_task1": {n: summary(d) for n, d in to_second.items()},
        "memory_off_task0": round(float((to_first["memory"] > off).mean()), 3),
        "memory_near_task1": round(float((to_second["memory"] < near).mean()), 3),
        "run_commit": record.get("git_commit", "")[:7], "commit": code_commit(),
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--seed", type=int, default=0, help="which states are held out")
    parser.add_argument("--held-out-episodes", type=int, default=2, help="of task 0, held out")
    parser.add_argument(
        "--episode-steps", type=int, default=500, help="Meta-World's episode length"
    )
    args = parser.parse_args()
    for run in args.runs:
        rng = np.random.default_rng(args.seed)
        row = overlap(run, rng, args.held_out_episodes, args.episode_steps)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
