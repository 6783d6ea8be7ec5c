"""The run directory: everything a run writes, and nothing elsewhere.

config.json       resolved TrainConfig + task list + git commit + package versions
metrics.jsonl     one JSON row per evaluation of all tasks
summary.json      the Continual World metrics of the run so far
policy.pt         the latest policy checkpoint (the deployment contract)
checkpoints/
  latest/         full training state: resumable (weights, Adam, alpha, buffer, RNGs)
  first-task-learned/  the same at the end of the first task's learning, before the
                  method's end-of-task step: what other methods' runs branch from
                  (`--keep-first-task`; continual/branching.py)
  task-XX-NAME/policy.pt   the policy at the end of each task
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ecd_robot.config import TrainConfig, dumps, provenance
from ecd_robot.envs.task_names import file_stem
from ecd_robot.errors import CheckpointError, RunDirectoryError
from ecd_robot.outputs import output_dir, replace_atomically

# What a resumable training state consists of (checkpoint.save_training_state writes all four).
CHECKPOINT_FILES = ("state.pt", "buffer.npz", "method.npz", "trainer.json")


@contextlib.contextmanager
def exclusive_lock(lock_file: Path, busy_message: str) -> Iterator[None]:
    """Hold an exclusive lock on `lock_file` (never blocks: busy raises `busy_message`)."""
    with lock_file.open("w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunDirectoryError(busy_message) from None
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


class RunDir:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.made_here = False  # `create` made the directory itself (so may remove it again)

    config_path = property(lambda self: self.path / "config.json")
    metrics_path = property(lambda self: self.path / "metrics.jsonl")
    summary_path = property(lambda self: self.path / "summary.json")
    policy_path = property(lambda self: self.path / "policy.pt")
    checkpoints = property(lambda self: self.path / "checkpoints")
    latest = property(lambda self: self.path / "checkpoints" / "latest")
    first_task_learned = property(lambda self: self.path / "checkpoints" / "first-task-learned")

    def missing_first_task_files(self) -> list[str]:
        """The files a complete kept first-task state (to branch from) lacks here."""
        return [n for n in CHECKPOINT_FILES if not (self.first_task_learned / n).is_file()]

    def has_kept_first_task(self) -> bool:
        return not self.missing_first_task_files()

    def resumable_checkpoint(self) -> Path | None:
        """The newest complete training state, or None before the first checkpoint.

        A kill between the two renames of `replace_dir` leaves only `latest.old`: use it.
        A checkpoint that exists but is incomplete, or finished tasks with no training state,
        is damage, not a fresh run: refused, because starting over would overwrite it.
        """
        for candidate in (self.latest, self.latest.with_name("latest.old")):
            if not candidate.is_dir():
                continue
            missing = [name for name in CHECKPOINT_FILES if not (candidate / name).is_file()]
            if missing:
                raise CheckpointError(
                    f"checkpoint {candidate} is damaged (missing {', '.join(missing)}); "
                    "refusing to resume, which would restart at step 0 and overwrite it. "
                    "Restore the files, or train afresh into another --out"
                )
            return candidate
        finished = sorted(self.checkpoints.glob("task-*")) if self.checkpoints.is_dir() else []
        if finished:
            raise CheckpointError(
                f"{self.path} has finished tasks ({finished[-1].name}) but no training state "
                f"in {self.latest}; refusing to resume from step 0 over them. Restore the "
                "checkpoint, or train afresh into another --out"
            )
        return None

    def exclusive(self) -> contextlib.AbstractContextManager[None]:
        """Hold the run's lock: two processes never train one run directory at once."""
        return exclusive_lock(
            self.path / ".train.lock",
            f"{self.path} is being trained by another process; wait for it or stop it",
        )

    def memory_path(self, index: int, name: str) -> Path:
        return self.path / "memories" / f"task-{index:02d}-{file_stem(name)}.npz"

    def task_policy_path(self, index: int, name: str) -> Path:
        return self.checkpoints / f"task-{index:02d}-{file_stem(name)}" / "policy.pt"

    @staticmethod
    def create(path: Path, config: TrainConfig, tasks: tuple[str, ...]) -> RunDir:
        """Make a new run directory; an existing non-empty one is never overwritten."""
        run = RunDir(path)
        run.made_here = not run.path.exists()
        if run.path.is_dir() and any(run.path.iterdir()):
            raise RunDirectoryError(
                f"run directory {run.path} already exists and is not empty; choose another --out "
                f"or continue it with `ecd train --resume {run.path}`"
            )
        output_dir(run.path, create=True)  # a file there, or under a file: refused first
        record = {"config": config.to_dict(), "tasks": list(tasks), **provenance()}
        run.config_path.write_text(dumps(record))
        return run

    def discard_unstarted(self) -> None:
        """Undo `create` for a run that failed before it started (a device torch does not have,
        a network too large for memory): a refused run leaves nothing behind, so the same
        --out works once the cause is fixed."""
        self.config_path.unlink(missing_ok=True)
        if self.made_here and self.path.is_dir() and not any(self.path.iterdir()):
            self.path.rmdir()

    @staticmethod
    def open(path: Path) -> RunDir:
        run = RunDir(path)
        if not run.config_path.is_file():
            raise RunDirectoryError(f"{run.path} is not a run directory (no config.json)")
        return run

    def read_record(self) -> dict[str, Any]:
        try:
            return json.loads(self.config_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(f"{self.config_path} is unreadable or corrupt: {exc}") from exc

    def read_summary(self) -> dict[str, Any]:
        """summary.json ({} before the first evaluation); a torn or corrupt one is refused by
        name, never read as "unfinished" or "no memory" (it is rewritten after every
        evaluation, so a kill mid-write can cut it; metrics.jsonl still holds every row)."""
        if not self.summary_path.exists():
            return {}
        try:
            summary = json.loads(self.summary_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CheckpointError(
                f"{self.summary_path} is unreadable or corrupt ({exc}); the run's metrics.jsonl "
                "still holds every evaluation"
            ) from exc
        if not isinstance(summary, dict):
            raise CheckpointError(f"{self.summary_path} is not a run summary (not a mapping)")
        return summary

    def read_config(self) -> TrainConfig:
        return TrainConfig.from_record(self.read_record()["config"])

    def append_metrics(self, row: dict[str, Any]) -> None:
        with self.metrics_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def read_metrics(self) -> list[dict[str, Any]]:
        if not self.metrics_path.is_file():
            return []
        try:
            text = self.metrics_path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise CheckpointError(f"{self.metrics_path} is unreadable or corrupt: {exc}") from exc
        rows = []
        for n, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
            except json.JSONDecodeError as exc:
                raise CheckpointError(f"{self.metrics_path} line {n} is corrupt: {exc}") from exc
            if not isinstance(row, dict) or "step" not in row:
                raise CheckpointError(f"{self.metrics_path} line {n} is not an evaluation row")
            rows.append(row)
        return rows

    def truncate_metrics(self, max_step: int) -> None:
        """Drop rows written after the checkpoint being resumed (they will be recomputed)."""
        if not self.metrics_path.is_file():
            return
        kept = []
        for line in self.metrics_path.read_text().splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill mid-write
            if row["step"] <= max_step:
                kept.append(json.dumps(row))
        self.metrics_path.write_text("".join(k + "\n" for k in kept))

    def write_summary(self, summary: dict[str, Any]) -> None:
        text = dumps(summary)
        replace_atomically(self.summary_path, lambda tmp: tmp.write_text(text))

    def replace_dir(self, staging: Path, final: Path) -> None:
        """Swap a fully written staging directory into place, never leaving none behind."""
        old = final.with_name(final.name + ".old")
        if final.exists():
            if old.exists():
                shutil.rmtree(old)
            final.rename(old)
        # From here until the rename, `old` is the resumable state (see resumable_checkpoint).
        staging.rename(final)
        if old.exists():
            shutil.rmtree(old)
