"""Continual World metrics, computed exactly as its `results_processing/tables.py` does.

Input: the evaluation rows of a run (`metrics.jsonl`), each with the global `step`, the index of
the task being trained (`train_task`) and the stochastic success of every task (`success`).

- average performance: per task, the mean success over the last K = 5 evaluations of the run,
  averaged over tasks;
- forgetting F_i = p_i(end of task i) - p_i(end of run), each the mean of the last K
  evaluations in that window; F is the mean over tasks;
- forward transfer FT_i = (AUC_i - AUC_i^ref) / (1 - AUC_i^ref), AUC_i the mean success of task
  i over its own training window and AUC_i^ref the same for a single-task reference run.

K is 5 as in Continual World, whose task windows hold 50 evaluations (the last 100k of 1M
steps). A run evaluated fewer than 50 times per task smooths over the same last tenth of the
window instead (`smoothing_window`, at least 1): with 4 evaluations per task, 5 would reach back
to the window's first evaluation (right after the random-action phase) and, for the average,
into the previous task.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

# The key of the per-task buffer size (the method's `buffer_size_per_task()`, summary.json's
# `buffer_size_per_task`) in an evaluation row of metrics.jsonl. It keeps the name rows were first
# written with: committed results and released policies' metrics.jsonl are read by it.
ROW_BUFFER_SIZE_PER_TASK = "kept_per_task"
LAST_K = 5  # Continual World smooths over the last 5 evaluations (100k steps at the default)
CW_EVALUATIONS_PER_TASK = 50  # 1M steps per task / an evaluation every 20k


def smoothing_window(steps_per_task: int, eval_every: int) -> int:
    """K: 5 at Continual World's density or above, else the last tenth of a task window."""
    per_task = max(1, steps_per_task // eval_every)
    return max(1, min(LAST_K, round(LAST_K * per_task / CW_EVALUATIONS_PER_TASK)))


def _success_matrix(rows: Sequence[dict[str, Any]]) -> np.ndarray:
    return np.array([row["success"] for row in rows], dtype=float)


def _window(rows: Sequence[dict[str, Any]], task: int) -> list[int]:
    return [k for k, row in enumerate(rows) if row["train_task"] == task]


def average_performance(
    rows: Sequence[dict[str, Any]], last_k: int = LAST_K
) -> tuple[float, list[float]]:
    """Mean over tasks of each task's mean success over the last `last_k` evaluations."""
    success = _success_matrix(rows)
    per_task = success[-last_k:].mean(axis=0)
    return float(per_task.mean()), per_task.tolist()


def forgetting(
    rows: Sequence[dict[str, Any]], num_tasks: int, last_k: int = LAST_K
) -> tuple[float, list[float]]:
    """F_i = p_i(i*Delta) - p_i(T) with last-K smoothing; tasks not yet trained are left out."""
    success = _success_matrix(rows)
    final = success[-last_k:].mean(axis=0)
    per_task: list[float] = []
    for i in range(num_tasks):
        window = _window(rows, i)
        if not window:
            continue
        at_end = success[window[-last_k:], i].mean()
        per_task.append(float(at_end - final[i]))
    return (float(np.mean(per_task)) if per_task else float("nan")), per_task


def task_auc(rows: Sequence[dict[str, Any]], task: int, column: int | None = None) -> float:
    """Mean success of task `task` over the evaluations inside its training window."""
    window = _window(rows, task)
    if not window:
        return float("nan")
    col = task if column is None else column
    return float(_success_matrix(rows)[window, col].mean())


def forward_transfer(
    rows: Sequence[dict[str, Any]], reference_aucs: Sequence[float | None]
) -> tuple[float, list[float | None]]:
    """Normalised-AUC forward transfer; tasks without a usable reference give None."""
    per_task: list[float | None] = []
    for i, ref in enumerate(reference_aucs):
        auc = task_auc(rows, i)
        if ref is None or math.isnan(auc) or ref >= 1.0:
            # FT is undefined when the reference solves the task from the first evaluation.
            per_task.append(None)
        else:
            per_task.append((auc - ref) / (1.0 - ref))
    values = [v for v in per_task if v is not None]
    return (float(np.mean(values)) if values else float("nan")), per_task


def summarize(
    rows: Sequence[dict[str, Any]],
    tasks: Sequence[str],
    buffer_size_per_task: dict[int, int],
    reference_aucs: Sequence[float | None] | None = None,
    last_k: int = LAST_K,
) -> dict[str, Any]:
    """The run's summary.json: all metrics plus per-task detail."""
    if not rows:
        return {"evaluations": 0, "tasks": list(tasks)}
    perf, perf_tasks = average_performance(rows, last_k)
    forg, forg_tasks = forgetting(rows, len(tasks), last_k)
    summary: dict[str, Any] = {
        "evaluations": len(rows),
        "smoothing_evaluations": last_k,
        "final_step": rows[-1]["step"],
        "tasks": list(tasks),
        "average_performance": perf,
        "performance_per_task": perf_tasks,
        "forgetting": forg,
        "forgetting_per_task": forg_tasks,
        # A list aligned with `tasks` (CW20 repeats names); None for tasks not finished yet.
        "buffer_size_per_task": [buffer_size_per_task.get(i) for i in range(len(tasks))],
        "mean_buffer_size_per_task": (
            float(np.mean(list(buffer_size_per_task.values()))) if buffer_size_per_task else 0.0
        ),
    }
    if reference_aucs is not None:
        ft, ft_tasks = forward_transfer(rows, reference_aucs)
        summary["forward_transfer"] = ft
        summary["forward_transfer_per_task"] = ft_tasks
    return summary


def reference_auc(rows: Sequence[dict[str, Any]], steps: int) -> float:
    """AUC of a single-task reference run over its first `steps` steps (head 0)."""
    window = [row for row in rows if row["step"] <= steps]
    if not window:
        return float("nan")
    return float(np.mean([row["success"][0] for row in window]))


def reference_aucs(
    references: Sequence[Path] | None, tasks: Sequence[str], steps_per_task: int
) -> list | None:
    """Per-task reference AUCs over the continual run's task window (mean over runs of a task).

    The AUC covers the reference's first `steps_per_task` steps, the length of the continual
    run's window; a reference that trained fewer steps cannot supply it and is refused.
    """
    if not references:
        return None
    from ecd_robot.continual.run_dir import RunDir
    from ecd_robot.errors import ConfigError

    by_task: dict[str, list[float]] = {}
    for ref in references:
        run = RunDir.open(ref)
        record = run.read_record()
        if len(record["tasks"]) != 1:
            raise ConfigError(f"reference run {ref} is not a single-task run")
        check_reference_length(str(ref), record["config"]["steps_per_task"], steps_per_task)
        auc = reference_auc(run.read_metrics(), steps_per_task)
        by_task.setdefault(record["tasks"][0], []).append(auc)
    return [float(np.mean(by_task[t])) if t in by_task else None for t in tasks]


def summarize_run(run_path: Path, references: Sequence[Path] | None = None) -> dict[str, Any]:
    """A run's Continual World metrics recomputed from its records (`ecd summary`), forward
    transfer included when single-task `references` are given; the method's name with them.
    The memory sizes are the method's to report: the trainer saved them after every task."""
    from ecd_robot.continual.run_dir import RunDir
    from ecd_robot.errors import ConfigError

    run = RunDir.open(run_path)
    record = run.read_record()
    tasks = tuple(record["tasks"])
    rows = run.read_metrics()
    if not rows:
        raise ConfigError(f"{run_path} has no evaluations yet (metrics.jsonl is empty)")
    kept = run.read_summary().get("buffer_size_per_task") or []
    sizes = {i: n for i, n in enumerate(kept) if n is not None}
    config = record["config"]
    refs = reference_aucs(references, tasks, config["steps_per_task"])
    last_k = smoothing_window(config["steps_per_task"], config["eval_every"])
    return summarize(rows, tasks, sizes, refs, last_k) | {"method": config["method"]}


def check_reference_length(name: str, reference_steps: int, steps_per_task: int) -> None:
    if reference_steps < steps_per_task:
        from ecd_robot.errors import ConfigError

        raise ConfigError(
            f"reference run {name} trained {reference_steps:,} steps, fewer than the "
            f"{steps_per_task:,} of a task window; forward transfer needs a reference at least "
            "as long"
        )
