"""Gathering run directories for a report and grouping them into variants (configs up to seed).

Inputs are run directories, sweep directories (their `runs/`) or any directory holding run
directories. Each run's metrics are recomputed from its `metrics.jsonl` with the library's
Continual World formulas; nothing is taken from a summary but the per-task buffer sizes, which
only the method knows.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecd_robot.config import TrainConfig, method_reads
from ecd_robot.continual import metrics
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.errors import ConfigError, RunDirectoryError

# Fields that change how a run is executed or saved, not what it learns: never a variant.
EXECUTION_FIELDS = frozenset(
    {"seed", "eval_workers", "checkpoint_every", "record_eval", "device", "torch_threads",
     "sac.update_backend"}
)  # fmt: skip


@dataclass
class RunResult:
    """One run directory, with its metrics recomputed from the evaluation rows."""

    path: Path
    config: dict[str, Any]  # flattened: top-level names and section.name
    tasks: tuple[str, ...]
    rows: list[dict[str, Any]]
    commit: str
    metaworld_version: str
    finished: bool
    buffer_size_per_task: list[int | None]
    # What the run keeps that is not transitions, at its end, by unit ("basis floats": 5.7e4)
    kept_besides_transitions: dict[str, float] = field(default_factory=dict)
    average_success: float = math.nan
    forgetting: float = math.nan
    forward_transfer: float = math.nan
    per_task_success: list[float] = field(default_factory=list)

    @property
    def seed(self) -> int:
        return int(self.config["seed"])

    @property
    def method(self) -> str:
        return str(self.config["method"])

    @property
    def mean_buffer_size_per_task(self) -> float:
        kept = [n for n in self.buffer_size_per_task if n is not None]
        return float(sum(kept) / len(kept)) if kept else 0.0


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in config.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _run_dirs_under(path: Path) -> list[Path]:
    if (path / "config.json").is_file():
        return [path]
    if not path.is_dir():
        raise RunDirectoryError(f"{path} does not exist or is not a directory")
    found = sorted(p.parent for p in path.rglob("config.json") if p.parent != path)
    # Only real run directories (with the trainer's record), never nested copies in checkpoints.
    return [p for p in found if "checkpoints" not in p.relative_to(path).parts]


# The methods that keep no transitions say in their summary's `memory_stats` what they keep
# instead (per finished task): its unit in the report, and whether the task's figure is the
# run's running total ("total": the last task's figure is the whole) or the task's own share
# ("share": the run keeps their sum).
KEPT_STATS = {
    "basis_floats": ("basis floats", "total"),  # gpm: every layer's stored basis vectors
    "regularizer_floats": ("penalty floats", "total"),  # ewc, l2: the weights and old parameters
    "owned_weights": ("owner bytes", "share"),  # packnet: one owner byte per kernel weight
}


def kept_besides_transitions(memory_stats: dict[str, dict[str, float]]) -> dict[str, float]:
    """What a run keeps that is not transitions, at its end, from its `memory_stats`."""
    if not memory_stats:
        return {}
    tasks = sorted(memory_stats, key=int)
    out: dict[str, float] = {}
    for key, (unit, kind) in KEPT_STATS.items():
        figures = [float(memory_stats[t][key]) for t in tasks if key in memory_stats[t]]
        if figures:
            out[unit] = figures[-1] if kind == "total" else sum(figures)
    return out


def _commits(record: dict[str, Any], summary: dict[str, Any]) -> str:
    """The code that started the run, then each other code that resumed it: `a1b2c3d→e4f5a6b`."""

    def short(entry: dict[str, Any]) -> str:
        return str(entry.get("git_commit", "unknown"))[:7] + (
            "+dirty" if entry.get("git_dirty") else ""
        )

    names = [short(record)]
    for resume in summary.get("resumes") or []:
        if short(resume) != names[-1]:
            names.append(short(resume))
    return "→".join(names)


class NoEvaluations(RunDirectoryError):
    """A run directory that has not evaluated yet."""


def _config_as_ran(saved: dict[str, Any]) -> dict[str, Any]:
    """The recorded config with the fields added since read as the run ran (a run from before
    an option existed is the same variant as a later one at that option's default); a config
    this version cannot read (a field since removed) is reported as it was saved."""
    try:
        return TrainConfig.from_record(saved).to_dict()
    except ConfigError:
        return saved


def load_run(path: Path) -> RunResult:
    """Read one run directory; a run that has not evaluated yet is an error naming it."""
    run = RunDir.open(path)
    record = run.read_record()
    rows = run.read_metrics()
    if not rows:
        raise NoEvaluations(
            f"{path} has no evaluations yet (metrics.jsonl is missing or empty); "
            "let it evaluate once or leave it out of the report"
        )
    summary = run.read_summary()
    tasks = tuple(record["tasks"])
    row_sizes = rows[-1].get(metrics.ROW_BUFFER_SIZE_PER_TASK)
    buffer_size_per_task = list(row_sizes or summary.get("buffer_size_per_task") or [])
    unfinished = [None] * (len(tasks) - len(buffer_size_per_task))
    return RunResult(
        path=path,
        config=flatten(_config_as_ran(record["config"])),
        tasks=tasks,
        rows=rows,
        commit=_commits(record, summary),
        metaworld_version=str(record.get("versions", {}).get("metaworld", "unknown")),
        finished=bool(summary.get("finished")),
        buffer_size_per_task=buffer_size_per_task + unfinished,
        kept_besides_transitions=kept_besides_transitions(summary.get("memory_stats") or {}),
    )


@dataclass
class Collected:
    runs: list[RunResult]
    left_out: list[str]  # why each left-out run directory is not in the report


def collect_runs(paths: Sequence[Path], include_unfinished: bool = False) -> Collected:
    """Every run directory in or under `paths`, each once.

    A run named directly must have evaluated. Runs found inside a folder (a sweep in progress)
    that have not evaluated, or (unless `include_unfinished`) have not finished, are left out
    and listed, so a report never mixes half-trained runs into its tables unannounced.
    """
    if not paths:
        raise ConfigError("give at least one run or sweep directory")
    seen: dict[Path, RunResult] = {}
    left_out: list[str] = []
    for path in paths:
        named = (Path(path) / "config.json").is_file()
        dirs = _run_dirs_under(Path(path))
        if not dirs:
            raise RunDirectoryError(f"{path} holds no run directories (no config.json found)")
        for d in dirs:
            key = d.resolve()
            if key in seen:
                continue
            try:
                run = load_run(d)
            except NoEvaluations:
                if named:
                    raise
                left_out.append(f"{d}: no evaluations yet")
                continue
            if not run.finished and not include_unfinished:
                left_out.append(
                    f"{d}: unfinished (last evaluation at step {run.rows[-1]['step']:,})"
                )
                continue
            seen[key] = run
    if not seen:
        raise RunDirectoryError(
            "no run to report: "
            + "; ".join(left_out)
            + " (--include-unfinished reports unfinished runs too)"
        )
    return Collected(list(seen.values()), left_out)


def split_references(runs: list[RunResult]) -> tuple[list[RunResult], list[RunResult]]:
    """(continual runs, single-task reference runs `single:TASK`)."""
    single = [r for r in runs if r.config["sequence"].startswith("single:")]
    continual = [r for r in runs if not r.config["sequence"].startswith("single:")]
    return continual, single


def check_one_sequence(runs: list[RunResult]) -> tuple[str, ...]:
    """The task list every run shares; runs of different sequences are refused, with who is who."""
    by_tasks: dict[tuple[str, ...], list[RunResult]] = {}
    for run in runs:
        by_tasks.setdefault(run.tasks, []).append(run)
    if len(by_tasks) == 1:
        return next(iter(by_tasks))
    parts = [
        f"{','.join(tasks) if len(tasks) <= 3 else runs[0].config['sequence']} "
        f"({len(runs)} runs, e.g. {runs[0].path})"
        for tasks, runs in by_tasks.items()
    ]
    raise ConfigError(
        "runs of different task sequences cannot share a report: "
        + "; ".join(parts)
        + ". Report each sequence separately"
    )


def smoothing_of(run: RunResult) -> int:
    return metrics.smoothing_window(
        int(run.config["steps_per_task"]), int(run.config["eval_every"])
    )


def score(runs: list[RunResult], references: list[RunResult]) -> None:
    """Fill each run's Continual World metrics (forward transfer where references exist).

    A reference's AUC covers the continual run's task window (its first steps_per_task steps);
    references that trained fewer steps or saw another observation layout are refused.
    """
    for run in runs:
        steps = int(run.config["steps_per_task"])
        last_k = smoothing_of(run)
        run.average_success, run.per_task_success = metrics.average_performance(run.rows, last_k)
        run.forgetting, _ = metrics.forgetting(run.rows, len(run.tasks), last_k)
        if not references:
            continue
        aucs_by_task: dict[str, list[float]] = {}
        for ref in references:
            metrics.check_reference_length(str(ref.path), int(ref.config["steps_per_task"]), steps)
            if ref.config["obs_layout"] != run.config["obs_layout"]:
                raise ConfigError(
                    f"reference run {ref.path} observes {ref.config['obs_layout']}, the runs "
                    f"{run.config['obs_layout']}; forward transfer needs the same observation"
                )
            aucs_by_task.setdefault(ref.tasks[0], []).append(metrics.reference_auc(ref.rows, steps))
        ref_aucs = [
            (sum(aucs_by_task[t]) / len(aucs_by_task[t])) if t in aucs_by_task else None
            for t in run.tasks
        ]
        run.forward_transfer, _ = metrics.forward_transfer(run.rows, ref_aucs)


@dataclass
class Variant:
    """Runs that share a config up to the seed (and execution-only fields)."""

    key: tuple[tuple[str, Any], ...]
    runs: list[RunResult]
    label: str = ""

    @property
    def method(self) -> str:
        return self.runs[0].method

    @property
    def config(self) -> dict[str, Any]:
        return self.runs[0].config

    @property
    def seeds(self) -> list[int]:
        return sorted(r.seed for r in self.runs)


def group_variants(runs: list[RunResult]) -> list[Variant]:
    """Group runs by config up to seed; label each by method plus the fields that tell it apart."""
    groups: dict[tuple, list[RunResult]] = {}
    for run in runs:
        key = tuple(
            sorted(
                (k, repr(v))
                for k, v in run.config.items()
                if k not in EXECUTION_FIELDS and method_reads(run.method, k)
            )
        )
        groups.setdefault(key, []).append(run)
    variants = [Variant(key, _one_per_seed(rs)) for key, rs in groups.items()]
    values: dict[str, set[str]] = {}
    for v in variants:
        for k, value in v.key:
            values.setdefault(k, set()).add(value)
    # A field tells variants apart when the variants that read it disagree on its value.
    differing = sorted(k for k, seen in values.items() if k != "method" and len(seen) > 1)
    for variant in variants:
        shown = [
            f"{k.rsplit('.', 1)[-1]}={variant.config.get(k)}"
            for k in differing
            if method_reads(variant.method, k)
        ]
        variant.label = variant.method + (f" ({', '.join(shown)})" if shown else "")
    return variants


def _one_per_seed(runs: list[RunResult]) -> list[RunResult]:
    """Runs of one variant sorted by seed; identical runs (same seed) count once."""
    by_seed: dict[int, RunResult] = {}
    for run in sorted(runs, key=lambda r: (r.seed, str(r.path))):
        by_seed.setdefault(run.seed, run)
    return list(by_seed.values())


# The paper's main setting: 1000 transitions per task, Fréchet weight 1.
MAIN_SETTING = {"replay.memory_size": 1000, "replay.frechet_weight": 1.0}


def main_variants(variants: list[Variant], method: str) -> list[Variant]:
    """The method's variants at the paper's main setting (1000 per task, Fréchet weight 1).

    A method run only at another setting gives that variant (its label says which); a method
    run at several settings at the main one (e.g. a kl_weight sweep) gives each of them.
    """
    mine = [v for v in variants if v.method == method]
    at_main = [v for v in mine if all(v.config.get(k, x) == x for k, x in MAIN_SETTING.items())]
    if at_main:
        return at_main
    return mine if len(mine) == 1 else []
