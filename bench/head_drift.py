"""How far each old head has moved by the end of a continual run, on its task's real states and
on the memory states whose KL was meant to hold it (issue 18, item 5: why does distillation's
fidelity win not show in continual learning?).

For each RUN (finished, its run directory holding `checkpoints/task-XX-NAME/policy.pt`, the
policy at the end of each task, and `policy.pt`, the final one) and each task k before the last:
the KL(old || new) of head k's pre-tanh Gaussians, old = the policy at the end of task k, new =
the final policy, with the old log sigma floored as the run's KL term floors it
(`replay.kl_log_std_floor`). Measured on
- the task's real states: its demonstrations for a demonstration learner (bc, dagger: the run's
  own, from the demo cache), the buffer kept at the end of the first learned task for SAC
  (`checkpoints/first-task-learned`, the run's own or its trunk's) or the last buffer where it
  still holds the task (perfect_memory's holds every task's; other SAC tasks are skipped), at
  most `--max-states` of them drawn at random;
- the memory's states (`memories/task-XX-NAME.npz`), where the method has one.
A memory that holds its head where the KL looks, but not on the task's real states, shows as a
small memory KL beside a large real one. Also per task: the mean action gap |tanh mu_old - tanh
mu_new| on the real states, the task's success at the end of its window and at the end of the
run, and a check that the stored old Gaussian of the memory is the end-of-task policy's.

Prints one JSON line per task and one summary line per run.

Usage: python bench/head_drift.py RUN [RUN ...] [--demos data/demos] [--max-states 5000]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from memory_distance import demo_states
from memory_overlap import buffer_states, first_task_buffer

from ecd_robot.config import TrainConfig, code_commit
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.policy import Policy, load_policy
from ecd_robot.rl.policy_kl import gaussian_kl

DEMO_LEARNERS = ("bc", "dagger")


def gaussian(policy: Policy, obs: np.ndarray, head: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Head `head`'s pre-tanh (mu, log sigma) on raw observations."""
    x = torch.from_numpy(np.asarray(obs, dtype=np.float32))
    return policy.gaussian(x, torch.full((len(x),), head, dtype=torch.long))


def _sig(x) -> float:
    """Four significant digits (a head barely moved still shows a nonzero KL)."""
    return float(f"{float(x):.4g}")


def drift(old: Policy, new: Policy, obs: np.ndarray, head: int, floor: float) -> dict[str, float]:
    """KL(old || new) per state, the old log sigma floored at `floor` as the run's KL term does."""
    mu_old, log_std_old = gaussian(old, obs, head)
    mu_new, log_std_new = gaussian(new, obs, head)
    kl = gaussian_kl(mu_old, log_std_old.clamp_min(floor), mu_new, log_std_new)
    gap = (torch.tanh(mu_old) - torch.tanh(mu_new)).norm(dim=-1)
    return {
        "states": len(obs),
        # How narrow the heads are here: the KL weighs a mean error by 1 / (2 sigma_new^2).
        "log_std_min_old": _sig(log_std_old.min()),
        "log_std_min_new": _sig(log_std_new.min()),
        "kl_mean": _sig(kl.mean()),
        "kl_median": _sig(kl.median()),
        "kl_p90": _sig(torch.quantile(kl, 0.9)),
        "action_gap_mean": _sig(gap.mean()),
    }


def real_states(run: Path, config: TrainConfig, index: int, task: str, demos: Path):
    """The task's real states, or None with the reason they are not kept."""
    if config.learner in DEMO_LEARNERS:
        return demo_states(demos, task, config.seed, index, config), None
    # The last buffer, where it still holds the task (perfect_memory never resets it), else the
    # buffer kept at the end of the first task.
    latest = run / "checkpoints" / "latest" / "buffer.npz"
    if latest.is_file():
        with np.load(latest, allow_pickle=False) as data:
            holds_task = bool((data["task"][: int(data["size"])] == index).any())
        if holds_task:
            return buffer_states(latest, index, at_least=1), None
    if index == 0:
        return buffer_states(first_task_buffer(run), 0, at_least=1), None
    return None, "a SAC run keeps no buffer of this task"


def successes(run_dir: RunDir) -> tuple[dict[int, list[float]], list[float]]:
    """Each task window's last evaluation (all tasks' success) and the run's last one."""
    rows = run_dir.read_metrics()
    end_of_window = {r["train_task"]: r["success"] for r in rows}  # the last row per task wins
    return end_of_window, rows[-1]["success"]


def measure(run: Path, demos: Path, max_states: int) -> None:
    record = json.loads((run / "config.json").read_text())
    config = TrainConfig.from_dict(record["config"])
    tasks = record["tasks"]
    run_dir = RunDir(run)
    final = load_policy(run / "policy.pt")
    end_of_window, at_end = successes(run_dir)
    floor = config.replay.kl_log_std_floor
    rng = np.random.default_rng(0)
    rows = []
    for index, task in enumerate(tasks[:-1]):
        task_policy = run_dir.task_policy_path(index, task)
        if not task_policy.is_file():
            raise SystemExit(f"{task_policy} is missing: the run's checkpoints are needed")
        old = load_policy(task_policy)
        row: dict = {"task": task, "index": index}
        real, why_not = real_states(run, config, index, task, demos)
        if real is None:
            row["real"] = why_not
        else:
            if len(real) > max_states:
                real = real[rng.choice(len(real), max_states, replace=False)]
            row["real"] = drift(old, final, real, index, floor)
        memory_path = run_dir.memory_path(index, task)
        if memory_path.is_file():
            with np.load(memory_path, allow_pickle=False) as memory:
                obs = memory["obs"]
                stored_mu = memory["mu_old"] if "mu_old" in memory.files else None
            row["memory"] = drift(old, final, obs, index, floor)
            if stored_mu is not None:  # a memory replayed through the KL keeps the old Gaussian
                mu_old, _ = gaussian(old, obs, index)
                error = (mu_old - torch.from_numpy(stored_mu)).abs().max()
                row["stored_mu_max_error"] = float(error)
        row["success_end_of_window"] = end_of_window.get(index, [None] * len(tasks))[index]
        row["success_final"] = at_end[index]
        rows.append(row)
        print(json.dumps(row), flush=True)

    def mean_of(part: str, key: str) -> float | None:
        values = [r[part][key] for r in rows if isinstance(r.get(part), dict)]
        return _sig(np.mean(values)) if values else None

    print(json.dumps({
        "bench": "head_drift", "run": str(run), "method": config.method,
        "learner": config.learner, "run_seed": config.seed,
        "memory_size": config.replay.memory_size, "commit": code_commit(),
        "run_commit": record.get("git_commit", "")[:7],
        # Over tasks: the per-task means (heavy-tailed: a few far states dominate) and medians.
        "kl_real_mean": mean_of("real", "kl_mean"), "kl_memory_mean": mean_of("memory", "kl_mean"),
        "kl_real_median": mean_of("real", "kl_median"),
        "kl_memory_median": mean_of("memory", "kl_median"),
        "action_gap_real": mean_of("real", "action_gap_mean"),
        "action_gap_memory": mean_of("memory", "action_gap_mean"),
    }), flush=True)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--demos", type=Path, default=Path("data/demos"))
    parser.add_argument("--max-states", type=int, default=5000)
    args = parser.parse_args()
    for run in args.runs:
        if not (run / "config.json").is_file() or not (run / "policy.pt").is_file():
            raise SystemExit(f"{run} is not a finished run directory (config.json, policy.pt)")
        measure(run, args.demos, args.max_states)


if __name__ == "__main__":
    main()
