"""Running a sweep: plan (what is finished, what resumes, what is new), then train on Ray.

The sweep directory holds `sweep.json` (the spec and the config of every run) and one run
directory per grid point under `runs/`. Running the same sweep again is its resumption:
finished runs are skipped, interrupted ones continue from their last checkpoint (the trainer's
own resume, so the result equals an uninterrupted run), new grid points are added. A run whose
saved config differs from the spec's is refused, never overwritten.

On a cluster (`--address`), the sweep directory must be on storage every node sees.

A sweep can outlast the machine it runs on, and checkpoints are not committed. With a records
directory (the spec's `records`, `--records`), every finished run's records (config.json,
metrics.jsonl, summary.json) are copied there as it finishes, for committing; and a run whose
records there say it finished, with the sweep's config, counts as finished and is not run again,
on any machine that has the checkout.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ecd_robot.config import TrainConfig, dumps, method_reads, provenance
from ecd_robot.continual.run_dir import RunDir, exclusive_lock
from ecd_robot.errors import CheckpointError, ConfigError, EcdError, RunDirectoryError
from ecd_robot.experiments.sweep_spec import PlannedRun, SweepSpec
from ecd_robot.outputs import replace_atomically

FINISHED, RESUME, NEW = "finished", "resume", "new"
FIRST_TASK_KEPT = "first task kept"  # how a run that learns only a trunk's first task ends
# A run in one of these states may still keep its first task for its branches.
UNDER_WAY = ("queued", "to resume", "starting", "running")
# What a finished run leaves to commit: no checkpoints, no recordings.
RECORD_FILES = ("config.json", "metrics.jsonl", "summary.json")


@dataclass
class RunPlan:
    run: PlannedRun
    path: Path
    status: str  # finished | resume | new
    in_records: bool = False  # finished, by the records directory's word
    trunk: RunPlan | None = None  # the run whose first task this new run branches from
    keeps_first_task: bool = False  # new runs branch from this one's first task
    # Learns only the first task of a finished trunk whose kept state is not on this machine
    # (its records say finished), in SWEEP/first-tasks/NAME, for that trunk's branches.
    first_task_only: bool = False


def assign_trunks(
    spec: SweepSpec, plans: list[RunPlan], out: Path, records: Path | None = None
) -> None:
    """With `share_first_task`, each new run that can branch (continual/branching.py) waits
    for a run of that method whose config is the same outside the methods' own fields (its
    seed included): one of this sweep's, else one already in the sweep directory or the
    records directory (trained by another sweep file of the same name and directory). The
    trunk keeps its first task."""
    if spec.share_first_task is None:
        return
    from ecd_robot.continual.branching import branch_refusal

    candidates = [p for p in plans if p.run.config.method == spec.share_first_task]
    planned = {p.run.name for p in plans}
    candidates += _trunks_in_directory(spec.share_first_task, out, planned)
    if records is not None:
        known = planned | {c.run.name for c in candidates}
        candidates += _trunks_in_records(spec.share_first_task, records, out, known)
    # One that never kept its first task and is past it cannot provide one; a finished one
    # (its records, a run from before first tasks were kept) can have its first task learned
    # again, to the bit (the same config and seed), which costs one task instead of a task in
    # every branch.
    usable = []
    for trunk in candidates:
        if not _passed_first_task_unkept(trunk):
            usable.append(trunk)
        elif trunk.status == FINISHED:
            usable.append(_first_task_again(trunk, out))
    candidates = usable
    for plan in plans:
        if plan.status != NEW or plan.run.config.method == spec.share_first_task:
            continue
        for trunk in candidates:
            if branch_refusal(trunk.run.config, plan.run.config) is None:
                plan.trunk = trunk
                trunk.keeps_first_task = trunk.status != FINISHED
                break
    plans += [t for t in candidates if t.first_task_only and any(p.trunk is t for p in plans)]


def _first_task_again(trunk: RunPlan, out: Path) -> RunPlan:
    """A plan that learns `trunk`'s first task again and keeps it (finished once it has)."""
    path = out / "first-tasks" / trunk.run.name
    run = PlannedRun(f"{trunk.run.name} (first task again)", trunk.run.values, trunk.run.config)
    status = FINISHED if RunDir(path).has_kept_first_task() else run_status(path, trunk.run.config)
    return RunPlan(run, path, status, first_task_only=True)


def _runs_of(method: str, root: Path, known: set[str]) -> list[tuple[RunDir, TrainConfig, bool]]:
    """(run, config, finished) for each run directory or records of `method` under `root`
    not named in `known`; damaged ones are skipped (their own sweep file names the damage)."""
    found = []
    for config_path in sorted(root.glob("*/config.json")):
        run = RunDir(config_path.parent)
        if run.path.name in known:
            continue
        try:
            config = run.read_config()
            if config.method == method:
                found.append((run, config, bool(run.read_summary().get("finished"))))
        except (CheckpointError, ConfigError):
            continue
    return found


def _trunks_in_records(method: str, records: Path, out: Path, known: set[str]) -> list[RunPlan]:
    """Finished runs of `method` whose records are all that is here (another sweep file's)."""
    return [
        RunPlan(PlannedRun(run.path.name, {}, config), out / "runs" / run.path.name, FINISHED, True)
        for run, config, finished in _runs_of(method, records, known)
        if finished
    ]


def _trunks_in_directory(method: str, out: Path, planned: set[str]) -> list[RunPlan]:
    """Runs of `method` in the sweep directory that this sweep file does not list."""
    return [
        RunPlan(PlannedRun(run.path.name, {}, config), run.path, FINISHED if finished else RESUME)
        for run, config, finished in _runs_of(method, out / "runs", planned)
    ]


def _passed_first_task_unkept(plan: RunPlan) -> bool:
    """A started run whose checkpoint is past its first task, which it did not keep."""
    run = RunDir(plan.path)
    if plan.status == NEW or run.first_task_learned.is_dir():
        return False
    try:
        state = json.loads((run.latest / "trainer.json").read_text())
    except (OSError, json.JSONDecodeError):
        return plan.status == FINISHED  # a finished run's records only, or no checkpoint yet
    return state.get("task_index", 0) >= 1


def _differences(
    saved: dict[str, Any], wanted: dict[str, Any], method: str, prefix: str = ""
) -> list[str]:
    """The fields that differ, but for those `method` does not read (config.METHOD_ONLY_FIELDS):
    a field another method reads, added since a run was recorded, leaves it the same run."""
    out = []
    for key in sorted(set(saved) | set(wanted)):
        a, b = saved.get(key), wanted.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _differences(a, b, method, f"{prefix}{key}.")
        elif a != b and method_reads(method, f"{prefix}{key}"):
            out.append(f"{prefix}{key} {a!r} (saved) vs {b!r} (sweep)")
    return out


def _check_same_config(
    path: Path,
    saved: dict[str, Any],
    config: TrainConfig,
    remedy: str = "restore the sweep file or use another --out",
) -> None:
    wanted = config.to_dict()
    if wanted["sac"]["update_backend"] == "auto":  # whatever it resolved to when it started
        wanted["sac"]["update_backend"] = saved.get("sac", {}).get("update_backend", "auto")
    # Compared as the run ran: a field added since it was recorded reads as that field's
    # behaviour before it existed (TrainConfig.from_record), so adding a field does not turn
    # every committed record and checkpointed run into "another config".
    try:
        as_ran = TrainConfig.from_record(saved).to_dict()
    except ConfigError as exc:
        raise ConfigError(f"run {path} has a config this version cannot read: {exc}") from exc
    clashes = _differences(as_ran, wanted, config.method)
    if clashes:
        raise ConfigError(
            f"run {path} was started with another config: {'; '.join(clashes)}; {remedy}"
        )


def run_status(path: Path, config: TrainConfig) -> str:
    """finished / resume / new for one run directory; a contradicting config is an error."""
    run = RunDir(path)
    if not run.config_path.is_file():
        if path.exists() and any(path.iterdir()):
            raise RunDirectoryError(f"{path} exists but is not a run directory; move it away")
        return NEW
    _check_same_config(path, run.read_record()["config"], config)
    try:
        if run.read_summary().get("finished"):
            return FINISHED
    except CheckpointError:
        pass  # a summary cut by a kill: unlike a reader, the sweep resumes it, which rewrites it
    return RESUME


def recorded_finished(path: Path, config: TrainConfig) -> bool:
    """Whether `path` holds the committed records of this run, finished: its config (the same
    as the sweep's, or an error) and a summary that says so."""
    if not (path / "config.json").is_file():
        return False
    run = RunDir(path)
    remedy = "restore the sweep file, or give the sweep another records directory"
    _check_same_config(path, run.read_record()["config"], config, remedy)
    try:
        return bool(run.read_summary().get("finished"))
    except CheckpointError as exc:
        raise RunDirectoryError(f"the records in {path} are incomplete or corrupt: {exc}") from exc


def save_records(run_path: Path, records: Path) -> None:
    """Copy a finished run's records into `records` (one file at a time, each whole: a kill
    leaves the old copy or the new one, and the summary, which marks the run finished, last)."""
    records.mkdir(parents=True, exist_ok=True)
    for name in RECORD_FILES:
        source = run_path / name
        if not source.is_file():
            continue  # metrics.jsonl is absent only for a run that never evaluated
        replace_atomically(records / name, lambda tmp, source=source: shutil.copyfile(source, tmp))


def plan_sweep(
    spec: SweepSpec, runs: list[PlannedRun], out: Path, records: Path | None = None
) -> list[RunPlan]:
    """Check the sweep directory (and the records directory) against the spec and classify
    every run."""
    record_path = out / "sweep.json"
    if record_path.is_file():
        try:
            record = json.loads(record_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise RunDirectoryError(f"{record_path} is unreadable or corrupt: {exc}") from exc
        if record.get("name") != spec.name:
            raise ConfigError(
                f"{out} holds sweep {record.get('name')!r}, not {spec.name!r}; use another --out"
            )
    elif out.exists() and any(out.iterdir()):
        raise RunDirectoryError(f"{out} exists and is not a sweep directory; use another --out")
    plans = []
    for run in runs:
        path = out / "runs" / run.name
        if records is not None and recorded_finished(records / run.name, run.config):
            plans.append(RunPlan(run, path, FINISHED, in_records=True))
        else:
            plans.append(RunPlan(run, path, run_status(path, run.config)))
    assign_trunks(spec, plans, out, records)
    return plans


def sync_records(plans: list[RunPlan], records: Path) -> list[str]:
    """Copy the records of every run the sweep directory finished that the records directory
    lacks (finished before it was named, or before a kill); their names."""
    copied = []
    for plan in plans:
        if plan.status == FINISHED and not plan.in_records:
            save_records(plan.path, records / plan.run.name)
            plan.in_records = True
            copied.append(plan.run.name)
    return copied


def write_sweep_record(spec: SweepSpec, plans: list[RunPlan], out: Path) -> None:
    """sweep.json: the spec, every run's name, grid values and config, who launched it."""
    out.mkdir(parents=True, exist_ok=True)
    record_path = out / "sweep.json"
    runs = {}
    if record_path.is_file():
        runs = json.loads(record_path.read_text()).get("runs", {})  # runs added earlier stay
    for plan in (p for p in plans if not p.first_task_only):  # the sweep's own runs
        runs[plan.run.name] = {
            "path": f"runs/{plan.run.name}",
            "values": plan.run.values,
            "config": plan.run.config.to_dict(),
        }
    record = {"name": spec.name, "spec": spec.to_dict(), "runs": runs, **provenance()}
    text = dumps(record)
    replace_atomically(record_path, lambda tmp: tmp.write_text(text))


# HTTP/2's client preface and an empty SETTINGS frame: every gRPC server (Ray's GCS and its
# client server both are) answers them with a SETTINGS frame of its own (RFC 9113, 3.4).
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
HTTP2_SETTINGS = 4


def check_address(address: str, timeout_s: float = 3.0) -> None:
    """Fail fast, before anything starts or is written, when no Ray cluster answers at an
    address: nothing listens, or something accepts the connection and stays silent (where
    `ray.init` waited for its own, much longer, reconnect timeouts), or it is not gRPC."""
    target = address.removeprefix("ray://")
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"Ray address {address!r} must be HOST:PORT or ray://HOST:PORT")
    advice = (
        "start one with `ray start --head` or leave out --address for a local Ray instance. "
        "Nothing was started."
    )
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s) as link:
            link.sendall(HTTP2_PREFACE)
            frame = link.recv(9)
    except TimeoutError:
        raise ConfigError(
            f"something at {address} accepted the connection but did not answer as a Ray "
            f"(gRPC) server within {timeout_s:g} s; {advice}"
        ) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"no Ray cluster answers at {address} ({exc}); {advice}") from None
    if len(frame) < 9 or frame[3] != HTTP2_SETTINGS:
        raise ConfigError(
            f"{address} answered, but not as a Ray (gRPC) server (got {frame[:16]!r}); {advice}"
        )


def check_devices(spec: SweepSpec, runs: list[PlannedRun]) -> None:
    """GPUs reserved for runs that train on the CPU, or the reverse, fail before anything runs."""
    devices = {run.config.device for run in runs}
    if spec.resources.gpus > 0 and devices == {"cpu"}:
        raise ConfigError(
            f"the sweep reserves {spec.resources.gpus:g} GPU(s) per run but its runs train on the "
            "CPU; add --set device=cuda, or drop the GPU request"
        )
    if "cuda" in devices and spec.resources.gpus <= 0:
        raise ConfigError(
            "runs with device cuda need a GPU reserved per run (Ray hides GPUs from tasks that "
            "did not ask for one): add --gpus-per-run 1 (or a fraction), or resources: {gpus: 1}"
        )


def _check_cluster_fits(spec: SweepSpec, todo: list[RunPlan]) -> None:
    """A run that no node can host would wait forever: say so instead."""
    import ray

    cpus = max(run_cpus(spec, p.run.config) for p in todo)
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    fits = any(r.get("CPU", 0) >= cpus and r.get("GPU", 0) >= spec.resources.gpus for r in nodes)
    if not fits:
        largest = max(nodes, key=lambda r: (r.get("GPU", 0), r.get("CPU", 0)), default={})
        raise ConfigError(
            f"no Ray node offers {cpus:g} CPU(s) and {spec.resources.gpus:g} GPU(s) for a run "
            f"(the largest has {largest.get('CPU', 0):g} CPUs, {largest.get('GPU', 0):g} "
            "GPUs); lower --cpus-per-run / --gpus-per-run (or the runs' eval_workers)"
        )


# ----------------------------------------------------------------------------- Ray side
def train_run(
    path: str,
    config: dict[str, Any],
    report: Callable[[dict], None],
    keep_first_task: bool = False,
    trunk: str | None = None,
    first_task_only: bool = False,
) -> dict:
    """Train (or resume) one run directory to its end; returns {state, summary|error}.

    `keep_first_task`: keep the first task's state for branches; `trunk`: a new run starts
    from that run directory's first task (continual/branching.py); `first_task_only`: stop
    once the first task is kept (state FIRST_TASK_KEPT)."""
    import os

    os.environ.setdefault("MUJOCO_GL", "egl")
    from ecd_robot.continual.registry import check_train_config
    from ecd_robot.continual.trainer import Trainer
    from ecd_robot.errors import TrainingInterrupted

    config_obj = TrainConfig.from_dict(config)
    run = RunDir(Path(path))
    last = [0.0]

    def progress(p: Any) -> None:
        now = time.monotonic()
        if p.event == "episode" and now - last[0] < 2.0:
            return  # throttled: the driver redraws about once a second anyway
        last[0] = now
        success = p.last_success
        report(
            {
                "global_step": p.global_step,
                "total_steps": p.steps_per_task * p.num_tasks,
                "task": f"{min(p.task_index + 1, p.num_tasks)}/{p.num_tasks}",
                "steps_per_s": round(p.steps_per_s, 1),
                "mean_success": None if success is None else sum(success) / len(success),
            }
        )

    try:
        if run.config_path.is_file():
            # A finished state resumes too: run() then only rewrites a summary a kill cut short.
            trainer = Trainer.resume(run, progress=progress, keep_first_task=keep_first_task)
        else:
            from ecd_robot.envs import resolve_sequence

            config_obj = check_train_config(config_obj)  # records the backend "auto" gets
            run = RunDir.create(run.path, config_obj, resolve_sequence(config_obj.sequence))
            try:
                if trunk is not None:
                    trainer = Trainer.branch(RunDir(Path(trunk)), config_obj, run, progress)
                else:
                    trainer = Trainer(config_obj, run, progress=progress,
                                      keep_first_task=keep_first_task)  # fmt: skip
            except BaseException:
                run.discard_unstarted()
                raise
        stop = config_obj.steps_per_task if first_task_only else None
        summary = trainer.run(stop_after_step=stop)
        return {"state": FINISHED, "summary": summary}
    except TrainingInterrupted as exc:
        if first_task_only and run.has_kept_first_task():
            return {"state": FIRST_TASK_KEPT}
        return {"state": "interrupted", "error": str(exc)}
    except EcdError as exc:
        return {"state": "failed", "error": str(exc)}


class _ProgressBoard:
    """A Ray actor the runs report to (works without a shared filesystem for progress)."""

    def __init__(self) -> None:
        self.rows: dict[str, dict[str, Any]] = {}

    def update(self, name: str, row: dict[str, Any]) -> None:
        self.rows[name] = row

    def snapshot(self) -> dict[str, dict[str, Any]]:
        return dict(self.rows)


def _remote_train(
    board: Any, name: str, path: str, config: dict[str, Any], cwd: str,
    keep_first_task: bool = False, trunk: str | None = None, first_task_only: bool = False,
) -> dict:  # fmt: skip
    import os

    # Relative paths in a config (the demo cache, a demos directory) mean what they mean to
    # `ecd train` run where the sweep was started, wherever Ray starts its workers.
    os.chdir(cwd)
    report = lambda row: board.update.remote(name, row)  # noqa: E731
    return train_run(path, config, report, keep_first_task, trunk, first_task_only)


def error_line(exc: BaseException) -> str:
    """The last line of an error's message, or its type when the message is empty."""
    lines = str(exc).strip().splitlines()
    return lines[-1] if lines else type(exc).__name__


@dataclass
class SweepOutcome:
    finished: list[str]
    skipped: list[str]
    failed: dict[str, str]
    interrupted: list[str]


def run_sweep(
    spec: SweepSpec,
    plans: list[RunPlan],
    address: str | None,
    on_progress: Callable[[dict[str, dict[str, Any]], dict[str, str]], None] | None = None,
    ray_init_kwargs: dict[str, Any] | None = None,
    records: Path | None = None,
) -> SweepOutcome:
    """Record the sweep (sweep.json) and train every unfinished run as a Ray task, holding the
    sweep's lock; Ctrl-C checkpoints the runs and stops. With `records`, each finished run's
    records are copied there (those finished before now first)."""
    import ray

    if address is not None:
        check_address(address)
    check_devices(spec, [p.run for p in plans])
    todo = [p for p in plans if p.status != FINISHED]
    outcome = SweepOutcome([], [p.run.name for p in plans if p.status == FINISHED], {}, [])
    kwargs = {"include_dashboard": False, "log_to_driver": False, **(ray_init_kwargs or {})}
    if address is not None:
        kwargs["address"] = address
    with _sweep_lock(plans):
        write_sweep_record(spec, plans, _sweep_dir(plans))  # under the lock: one writer
        if records is not None:
            sync_records(plans, records)
        if not todo:
            return outcome
        ray.init(**kwargs)
        previous = _stop_on_signals()
        try:
            _check_cluster_fits(spec, todo)
            return _drive(ray, spec, todo, outcome, on_progress, records)
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            ray.shutdown()


def run_cpus(spec: SweepSpec, config: TrainConfig) -> float:
    """CPUs reserved for a run: the spec's, else its trainer plus its evaluation workers."""
    return spec.resources.cpus if spec.resources.cpus is not None else 1 + config.eval_workers


def _drive(
    ray: Any,
    spec: SweepSpec,
    todo: list[RunPlan],
    outcome: SweepOutcome,
    on_progress: Callable[[dict[str, dict[str, Any]], dict[str, str]], None] | None,
    records: Path | None = None,
) -> SweepOutcome:
    """Submit, watch and collect the runs; Ctrl-C asks each running run to checkpoint."""
    board = ray.remote(num_cpus=0)(_ProgressBoard).remote()
    task = ray.remote(_remote_train)
    limit = spec.max_concurrent or len(todo)
    waiting = list(todo)
    running: dict[Any, RunPlan] = {}
    cancelled: set[Any] = set()
    states = {p.run.name: ("queued" if p.status == NEW else "to resume") for p in todo}
    rows: dict[str, dict[str, Any]] = {}
    stopping = False
    while waiting or running:
        try:
            submitted = False
            while len(running) < limit and not stopping:
                picked = _next_run(waiting, states)
                if picked is None:
                    break
                plan, trunk = picked
                waiting.remove(plan)
                options = {"num_cpus": run_cpus(spec, plan.run.config),
                           "num_gpus": spec.resources.gpus, "max_retries": 0}  # fmt: skip
                ref = task.options(**options).remote(
                    board, plan.run.name, str(plan.path), plan.run.config.to_dict(),
                    str(Path.cwd()), plan.keeps_first_task, trunk, plan.first_task_only,
                )  # fmt: skip
                running[ref] = plan
                # Until its first report: Ray may still queue it, or a branch builds its memory
                # of the first task (minutes), so it is no longer waiting for anything.
                states[plan.run.name] = "starting"
                submitted = True
            for plan in waiting:
                if plan.trunk is not None and states[plan.run.name] == "queued":
                    states[plan.run.name] = "waiting for its trunk"
            if submitted and on_progress is not None:  # shown now: a run may report within the wait
                on_progress(rows, dict(states))
            done, _ = ray.wait(list(running), num_returns=1, timeout=1.0)
            for ref in done:
                plan = running.pop(ref)
                _collect(ray, ref, plan, ref in cancelled, states, outcome)
                if records is not None and states[plan.run.name] == FINISHED:
                    save_records(plan.path, records / plan.run.name)
            rows = ray.get(board.snapshot.remote())
            for plan in running.values():  # "running" once it reports, not while Ray queues it
                if plan.run.name in rows:
                    states[plan.run.name] = "running"
            if on_progress is not None:
                on_progress(rows, dict(states))
        except KeyboardInterrupt:
            if stopping:  # second Ctrl-C: stop now, the last checkpoints stand
                for ref, plan in running.items():
                    ray.cancel(ref, force=True)
                    outcome.interrupted.append(plan.run.name)
                break
            stopping = True
            outcome.interrupted += [p.run.name for p in waiting]
            waiting.clear()
            for ref in running:  # SIGINT in each run: it finishes its episode, checkpoints
                ray.cancel(ref)
                cancelled.add(ref)
    return outcome


def _next_run(waiting: list[RunPlan], states: dict[str, str]) -> tuple[RunPlan, str | None] | None:
    """The next run to start and the trunk it branches from (None: it learns every task), or
    None while every waiting run waits for a trunk.

    Trunks go first, so that branches can; then the runs whose start lives only on this machine
    (a branch whose trunk has kept its first task, a run to resume from its checkpoint), as a
    sweep may end with the machine; then runs that learn from scratch, which can start anywhere.
    File order otherwise."""

    def trunk_of(plan: RunPlan) -> tuple[bool, str | None]:
        if plan.trunk is None:
            return True, None
        if RunDir(plan.trunk.path).has_kept_first_task():
            return True, str(plan.trunk.path)
        # Ready anyway once the trunk will keep no first task (finished before, failed, stopped).
        return states.get(plan.trunk.run.name) not in UNDER_WAY, None

    def rank(plan: RunPlan, trunk: str | None) -> int:
        if plan.keeps_first_task:
            return 0
        checkpointed = plan.status == RESUME and RunDir(plan.path).latest.is_dir()
        return 1 if trunk is not None or checkpointed else 2

    ready = [(plan, trunk) for plan in waiting for ok, trunk in [trunk_of(plan)] if ok]
    return min(ready, key=lambda pair: rank(*pair), default=None)  # min: the first of a rank


def _collect(
    ray: Any, ref: Any, plan: RunPlan, cancelled: bool, states: dict, outcome: SweepOutcome
) -> None:
    name = plan.run.name
    try:
        result = ray.get(ref)
    except ray.exceptions.RayError as exc:
        if cancelled:  # stopped on request before it could return its checkpointed state
            result = {"state": "interrupted", "error": "cancelled"}
        else:  # a crash inside the run
            result = {"state": "failed", "error": error_line(exc)}
    states[name] = result["state"]
    if result["state"] == FINISHED:
        outcome.finished.append(name)
    elif result["state"] == FIRST_TASK_KEPT:
        pass  # not one of the sweep's runs: its branches report
    elif result["state"] == "interrupted":
        outcome.interrupted.append(name)
    else:
        outcome.failed[name] = result["error"]


def _sweep_dir(plans: list[RunPlan]) -> Path:
    return plans[0].path.parent.parent  # SWEEP/runs/NAME (and SWEEP/first-tasks/NAME)


def _sweep_lock(plans: list[RunPlan]) -> contextlib.AbstractContextManager[None]:
    """One driver per sweep directory: a second `ecd sweep` on a live sweep is refused."""
    out = _sweep_dir(plans)
    out.mkdir(parents=True, exist_ok=True)
    return exclusive_lock(
        out / ".sweep.lock",
        f"{out} is being run by another `ecd sweep`; wait for it or stop it (Ctrl-C)",
    )


def _stop_on_signals() -> dict[int, Any]:
    """Ctrl-C and SIGTERM both stop the sweep gracefully (KeyboardInterrupt in the loop)."""

    def interrupt(_signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, interrupt)
    except ValueError:
        pass  # not the main thread: the caller handles stopping
    return previous
