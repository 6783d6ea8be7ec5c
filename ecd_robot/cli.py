"""The `ecd` command line: parse, call the library, print. Errors become one-line messages."""

from __future__ import annotations

import dataclasses
import functools
import inspect
import json
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

# Headless offscreen rendering unless the user chose a backend (before anything imports mujoco).
os.environ.setdefault("MUJOCO_GL", "egl")

from ecd_robot.config import SECTIONS, TrainConfig, apply_overrides, load_config_file, provenance
from ecd_robot.distill import OFSS_RESET_EVERY
from ecd_robot.errors import ConfigError, EcdError, UnknownNameError
from ecd_robot.option_limits import check_options
from ecd_robot.outputs import output_dir, output_file, write_text_safely

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Continual robot learning with Experience Consistency Distillation.",
)


def _console(stderr: bool = False) -> Console:
    """Rich's console. Without a terminal (a log file, a pipe) rich would hard-wrap every line at
    80 columns; there text lines are left whole and tables get 160 (COLUMNS still decides)."""
    plain = Console(stderr=stderr)
    if plain.is_terminal or "COLUMNS" in os.environ:
        return plain
    return Console(stderr=stderr, width=160, soft_wrap=True)


console = _console()
err_console = _console(stderr=True)


def handle_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Turn EcdError into `error: message` and exit 1; an interrupted run exits 130."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from ecd_robot.errors import TrainingInterrupted

        try:
            check_options(fn.__name__, kwargs)  # every numeric option, before any work
            return fn(*args, **kwargs)
        except TrainingInterrupted as exc:
            err_console.print(f"[yellow]{exc}[/yellow]", highlight=False, soft_wrap=True)
            raise typer.Exit(130) from None
        except EcdError as exc:
            # The message may contain brackets (arrays, lists): never read it as markup.
            err_console.print(
                f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True
            )
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            # Only training has checkpoints to speak of; elsewhere Ctrl-C just stops the work.
            said = "the last checkpoint stands" if fn.__name__ == "train" else "nothing more done"
            err_console.print(f"[yellow]stopped (Ctrl-C); {said}[/yellow]")
            raise typer.Exit(130) from None

    return wrapper


# --------------------------------------------------------------------------- config flags
def _config_fields() -> list[tuple[str, str | None, dataclasses.Field]]:
    """(flag name, section, field) for every TrainConfig leaf; nested fields are flat flags."""
    out: list[tuple[str, str | None, dataclasses.Field]] = []
    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        if f.name not in SECTIONS:
            out.append((f.name, None, f))
    for section in SECTIONS:
        for f in dataclasses.fields(getattr(defaults, section)):
            out.append((f.name, section, f))
    names = [name for name, _, _ in out]
    assert len(names) == len(set(names)), "config flag names must be unique"
    return out


def _flag_type(f: dataclasses.Field) -> type:
    kind = {"int": int, "float": float, "str": str, "bool": bool}
    text = str(f.type).replace(" | None", "")
    return kind.get(text, str)


def _flatten(config: TrainConfig) -> dict[str, Any]:
    nested = dataclasses.asdict(config)
    flat = {k: v for k, v in nested.items() if k not in SECTIONS}
    for section in SECTIONS:
        flat.update(nested[section])
    return flat


def _defaults() -> dict[str, Any]:
    return _flatten(TrainConfig())


def _overrides_from_flags(values: dict[str, Any]) -> dict[str, Any]:
    """Nested override dict from the flags that were given (None = not given)."""
    data: dict[str, Any] = {}
    for name, section, _ in _config_fields():
        value = values.get(name)
        if value is None:
            continue
        if section is None:
            data[name] = value
        else:
            data.setdefault(section, {})[name] = value
    return data


def _with_config_flags(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Give `fn` one `--flag` per config field, collected into its `flags` dict argument."""
    sig = inspect.signature(fn, eval_str=True)
    own = [p for p in sig.parameters.values() if p.name != "flags"]
    defaults = _defaults()
    extra = []
    for name, section, f in _config_fields():
        flag = "--" + name.replace("_", "-")
        typ = _flag_type(f)
        where = f"{section}." if section else ""
        help_text = f"config {where}{name} (default {defaults[name]})"
        if typ is bool:
            option = typer.Option(None, f"{flag}/--no-{flag[2:]}", help=help_text)
        else:
            option = typer.Option(None, flag, help=help_text)
        extra.append(
            inspect.Parameter(
                name,
                inspect.Parameter.KEYWORD_ONLY,
                default=option,
                annotation=Optional[typ],  # noqa: UP045
            )
        )

    @functools.wraps(fn)
    def wrapper(**kwargs: Any) -> Any:
        flags = {k: kwargs.pop(k) for k in list(kwargs) if k in defaults}
        return fn(flags=flags, **kwargs)

    params = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own] + extra
    wrapper.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    return wrapper


# --------------------------------------------------------------------------- train
def _resolve_config(
    config_file: Path | None, flags: dict[str, Any], base: TrainConfig | None = None
) -> TrainConfig:
    """Defaults (or `base`), then the config file, then the flags; checked."""
    config = TrainConfig() if base is None else base
    if config_file is not None:
        config = apply_overrides(config, load_config_file(config_file))
    config = apply_overrides(config, _overrides_from_flags(flags))
    from ecd_robot.continual.registry import check_train_config

    return check_train_config(config)


def _check_resume_flags(saved: TrainConfig, flags: dict[str, Any]) -> None:
    saved_flat = _flatten(saved)
    clashes = [
        f"--{k.replace('_', '-')} {v} (run has {saved_flat[k]})"
        for k, v in flags.items()
        if v is not None and v != saved_flat[k]
    ]
    if clashes:
        raise ConfigError(
            "resuming with settings that contradict the saved run: "
            + ", ".join(clashes)
            + "; drop them, or start a new run with --out"
        )


class _ProgressView:
    """Rich progress display: task, step, steps/s, latest success."""

    def __init__(self) -> None:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self.bar = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed:>9,.0f}/{task.total:,.0f}"),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"),
            TextColumn("{task.fields[success]}"),
            TimeElapsedColumn(),
            console=console,
        )
        self.ids: dict[int, Any] = {}

    def __call__(self, p: Any) -> None:
        if p.event == "message":
            self.bar.console.print(p.message)
            return
        if p.event == "evaluation" and p.last_success is not None:
            # One line per evaluation also lands in log files, where the bar does not.
            shown = " ".join(f"{x:.2f}" for x in p.last_success)
            self.bar.console.print(
                f"step {p.global_step:>9,} · task {p.task_index + 1}/{p.num_tasks} · "
                f"{p.steps_per_s:5.0f} steps/s · success [{shown}]",
                highlight=False,
            )
        if p.task_index >= p.num_tasks:
            return
        if p.task_index not in self.ids:
            label = f"{p.task_index + 1}/{p.num_tasks} {p.task_name}"
            self.ids[p.task_index] = self.bar.add_task(
                label, total=p.steps_per_task, rate=0.0, success="success —"
            )
        success = "success —"
        if p.last_success is not None:
            success = f"success {p.last_success[min(p.task_index, len(p.last_success) - 1)]:.2f}"
            success += f" | mean {sum(p.last_success) / len(p.last_success):.2f}"
        self.bar.update(
            self.ids[p.task_index], completed=p.task_step, rate=p.steps_per_s, success=success
        )


def _print_summary(summary: dict[str, Any]) -> None:
    table = Table(title=f"{summary.get('method', '')} — evaluations: {summary['evaluations']}")
    table.add_column("task")
    table.add_column("final success", justify="right")
    table.add_column("forgetting", justify="right")
    table.add_column("kept transitions", justify="right")
    tasks = summary["tasks"]
    perf = summary.get("performance_per_task", [float("nan")] * len(tasks))
    forg = summary.get("forgetting_per_task", [])
    kept = summary.get("buffer_size_per_task", [None] * len(tasks))
    for i, name in enumerate(tasks):
        f = f"{forg[i]:+.2f}" if i < len(forg) else "—"
        k = "—" if kept[i] is None else str(kept[i])
        table.add_row(f"{i}: {name}", f"{perf[i]:.2f}", f, k)
    console.print(table)
    if summary["evaluations"]:
        kept_mean = summary["mean_buffer_size_per_task"]
        line = (
            f"average performance {summary['average_performance']:.3f} · forgetting "
            f"{summary['forgetting']:.3f} · mean kept per task {kept_mean:.0f}"
        )
        if "forward_transfer" in summary:
            line += f" · forward transfer {summary['forward_transfer']:.3f}"
        console.print(line)


@app.command()
@handle_errors
@_with_config_flags
def train(
    out: Annotated[Optional[Path], typer.Option(help="new run directory")] = None,  # noqa: UP045
    resume: Annotated[
        Optional[Path], typer.Option(help="continue this interrupted run")  # noqa: UP045
    ] = None,
    config_file: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--config", help="YAML/JSON file of config fields (flags override it)"),
    ] = None,
    reference: Annotated[
        Optional[list[Path]],  # noqa: UP045
        typer.Option(help="single-task reference run(s) for forward transfer; repeatable"),
    ] = None,
    keep_first_task: Annotated[
        bool,
        typer.Option(
            help="keep the state at the end of the first task's learning, for other "
            "methods' runs to branch from (--branch-from)"
        ),
    ] = False,
    branch_from: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            help="start from this run's kept first task (its config, with --method and "
            "the other flags on top): learn the first task once for many methods"
        ),
    ] = None,
    flags: dict[str, Any] | None = None,
) -> None:
    """Train a continual SAC agent on a task sequence (or resume an interrupted run)."""
    from ecd_robot.continual.metrics import reference_aucs
    from ecd_robot.continual.run_dir import RunDir
    from ecd_robot.continual.trainer import Trainer
    from ecd_robot.envs import resolve_sequence

    flags = flags or {}
    view = _ProgressView()
    if resume is not None:
        if out is not None or config_file is not None:
            raise ConfigError(
                "--resume continues a run in place; do not combine it with --out/--config"
            )
        if branch_from is not None:
            raise ConfigError("--resume continues a run in place; --branch-from starts a new one")
        run = RunDir.open(resume)
        saved = run.read_config()
        _check_resume_flags(saved, flags)
        refs = reference_aucs(reference, resolve_sequence(saved.sequence), saved.steps_per_task)
        trainer = Trainer.resume(
            run, progress=view, reference_aucs=refs, keep_first_task=keep_first_task
        )
        if trainer.state.finished:
            console.print(f"{resume} has already finished; its summary:")
            _print_summary(run.read_summary())
            return
        console.print(f"resuming {resume} at step {trainer.state.global_step:,}")
    else:
        trunk = None if branch_from is None else RunDir.open(branch_from)
        base = None if trunk is None else trunk.read_config()
        config = _resolve_config(config_file, flags, base)
        tasks = resolve_sequence(config.sequence)
        if out is None:
            out = Path("runs") / f"{config.method}-s{config.seed}-{time.strftime('%Y%m%d-%H%M%S')}"
        refs = reference_aucs(reference, tasks, config.steps_per_task)
        if keep_first_task and (trunk is not None or len(tasks) < 2):
            raise ConfigError(
                "--keep-first-task keeps a first task for later tasks' branches: a branch has "
                "its trunk's, and a one-task sequence has no later task"
            )
        if trunk is not None:  # refused before the run directory exists when it cannot branch
            from ecd_robot.continual.branching import check_branch

            check_branch(trunk, config)
        run = RunDir.create(out, config, tasks)
        try:
            if trunk is not None:
                trainer = Trainer.branch(trunk, config, run, progress=view, reference_aucs=refs)
                console.print(f"branching from {trunk.path} at step {trainer.state.global_step:,}")
            else:
                trainer = Trainer(config, run, progress=view, reference_aucs=refs,
                                  keep_first_task=keep_first_task)  # fmt: skip
        except BaseException:
            run.discard_unstarted()
            raise
        console.print(f"run directory: {run.path}")
    with view.bar:
        summary = trainer.run()
    _print_summary(summary)
    console.print(f"metrics: {run.metrics_path}   policy: {run.policy_path}")


# --------------------------------------------------------------------------- eval
def _results_dir(policy_path: Path | None) -> Path:
    """Where an evaluation's JSON goes by default: next to a run's policy; the working
    directory for the scripted expert or a released policy (whose folder stays as released)."""
    if policy_path is None or (policy_path.parent / "card.json").is_file():
        return Path.cwd()
    return policy_path.parent


def _eval_ur5e_sim(
    source: str,
    checkpoint: Path | None,
    tasks: str | None,
    episodes: int,
    seed: int,
    cameras: tuple[Path | None, bool],
    out: Path | None,
    record: Path | None = None,
    randomize: str | None = None,
) -> None:
    """`ecd eval --robot ur5e-sim`: each task's deterministic policy on the simulated UR5e and in
    Meta-World, seeds seed..seed+episodes-1. With `randomize`, the simulated UR5e runs twice,
    nominal and perturbed: the sim-to-sim gap next to Meta-World's, one table."""
    from ecd_robot.deploy.table_iv import plan_table_iv, run_table_iv
    from ecd_robot.world.perturbations import parse_randomization

    perturbations = parse_randomization(randomize)
    chosen = [t.strip() for t in tasks.split(",")] if tasks else None
    plan = plan_table_iv(source, checkpoint, chosen, *cameras)
    if out is None:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        out = _results_dir(plan.checkpoint) / f"eval-ur5e-sim-{stamp}.json"
    out = output_file(out)  # before any episode: a late refusal would lose them all
    if record is not None:
        output_dir(record, "--record")
    seeds = list(range(seed, seed + episodes))

    def run(spec: dict[str, float], label: str) -> dict:
        recordings = record if record is None or not spec else record / "randomized"
        return run_table_iv(
            plan, seeds, record_dir=recordings, compare=not spec, randomize=spec,
            on_task=lambda task: console.print(f"[bold]{task}[/bold]{label}"),
            on_episode=_print_episode,
        )  # fmt: skip

    result = run({}, "")
    if perturbations:
        randomised = run(perturbations, f" ({randomize})")
        for nominal, perturbed in zip(result["tasks"], randomised["tasks"], strict=True):
            nominal["summary"]["ur5e_sim_randomized_success"] = perturbed["summary"][
                "ur5e_sim_success"
            ]
        result["randomized"] = randomised
    _print_ur5e_table([r["summary"] for r in result["tasks"]], randomize)
    write_text_safely(out, json.dumps(result, indent=2) + "\n")
    console.print(f"written: {out}")


# Options that `eval --robot ur5e-sim` and `deploy --sim` share.
CalibrationOption = Annotated[
    Optional[Path],  # noqa: UP045
    typer.Option(
        help="camera calibration YAML (default: the rig's: $ECD_CALIBRATION_DIR or calibration/, "
        "else the shipped one)"
    ),
]
GroundTruthOption = Annotated[
    bool, typer.Option(help="simulation only: use the simulated camera's true model")
]


@app.command("eval")
@handle_errors
def eval_cmd(
    target: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Argument(help="run directory, policy.pt, released policy (or give --policy)"),
    ] = None,
    policy_opt: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(
            "--policy",
            help="run directory, policy.pt, released policy (policies/NAME or NAME), or "
            "'scripted' (--robot ur5e-sim only)",
        ),
    ] = None,
    robot: Annotated[
        str, typer.Option(help="'metaworld' (the Sawyer in Meta-World) or 'ur5e-sim'")
    ] = "metaworld",
    checkpoint: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="a policy.pt (or a checkpoints/task-XX directory) to use instead"),
    ] = None,
    tasks: Annotated[
        Optional[str], typer.Option(help="comma-separated subset of the policy's tasks")  # noqa: UP045
    ] = None,
    episodes: Annotated[int, typer.Option(help="stochastic episodes per task")] = 10,
    deterministic_episodes: Annotated[int, typer.Option(help="deterministic episodes")] = 1,
    seed: Annotated[int, typer.Option(help="evaluation seed")] = 0,
    workers: Annotated[int, typer.Option(help="evaluation processes (0: in-process)")] = 2,
    out: Annotated[
        Optional[Path], typer.Option(help="where to write the JSON table")  # noqa: UP045
    ] = None,
    calibration: CalibrationOption = None,
    ground_truth_calibration: GroundTruthOption = False,
    record: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="record every episode to MCAP in this directory (frames included)"),
    ] = None,
    randomize: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(
            help="--robot ur5e-sim: perturb every episode, NAME=MAG,... (camera_position mm, "
            "camera_rotation deg, camera_focal, lighting, contrast, marker_size, pixel_noise, "
            "dropout, observation_latency s, command_latency s, servo_lag s, object_mass, "
            "friction; see README)"
        ),
    ] = None,
) -> None:
    """Evaluate a policy on its tasks and print a per-task success table: in Meta-World, or
    (--robot ur5e-sim) on the simulated UR5e through the full deployment pipeline next to
    Meta-World on the same seeds, Table IV's two rows."""
    from ecd_robot.continual.evaluation import Evaluator
    from ecd_robot.policy import load_policy

    if (target is None) == (policy_opt is None):
        raise ConfigError("give the policy once: as the argument or as --policy")
    source = str(target) if target is not None else policy_opt
    if robot == "ur5e-sim":
        cameras = (calibration, ground_truth_calibration)
        _eval_ur5e_sim(source, checkpoint, tasks, episodes, seed, cameras, out, record, randomize)
        return
    if robot != "metaworld":
        raise ConfigError(f"unknown robot {robot!r}; valid: metaworld, ur5e-sim")
    if randomize:
        raise ConfigError("--randomize perturbs the simulated UR5e: use --robot ur5e-sim")
    if source == "scripted":
        raise ConfigError("--policy scripted is for --robot ur5e-sim (the deployment pipeline)")
    policy = load_policy(source, checkpoint)
    path = policy.path
    indices = list(range(len(policy.tasks)))
    if tasks:
        indices = [policy.head_index(name.strip()) for name in tasks.split(",")]
    out = output_file(out or _results_dir(path) / f"eval-{time.strftime('%Y%m%d-%H%M%S')}.json")
    if record is not None:
        output_dir(record, "--record")
    evaluator = Evaluator(
        policy.tasks, policy.meta.obs_layout, episodes, deterministic_episodes, workers
    )
    try:
        results = evaluator.evaluate(policy.actor, seed, indices, policy.meta, record_dir=record)
    finally:
        evaluator.close()
    table = Table(title=f"{path} — {episodes} stochastic + {deterministic_episodes} deterministic")
    for column in ("head", "task", "success", "success (det.)", "return"):
        table.add_column(column, justify="right" if column != "task" else "left")
    for r in results:
        det = "—" if deterministic_episodes == 0 else f"{r.success_deterministic:.2f}"
        table.add_row(
            str(r.task_index), r.task_name, f"{r.success:.2f}", det, f"{r.episode_return:.1f}"
        )
    console.print(table)
    mean = sum(r.success for r in results) / len(results)
    console.print(f"mean success {mean:.3f}")
    record = {
        "policy": str(path),
        "episodes": episodes,
        "deterministic_episodes": deterministic_episodes,
        "seed": seed,
        "mean_success": mean,
        "tasks": [dataclasses.asdict(r) for r in results],
    }
    write_text_safely(out, json.dumps(record, indent=2) + "\n")
    console.print(f"written: {out}")


@app.command()
@handle_errors
def release(
    run: Annotated[Path, typer.Argument(help="a finished run directory")],
    name: Annotated[str, typer.Option(help="the release's name: policies/NAME")],
    out: Annotated[Path, typer.Option(help="where released policies live")] = Path("policies"),
    episodes: Annotated[int, typer.Option(help="evaluation episodes per task")] = 10,
    seed: Annotated[int, typer.Option(help="evaluation seed (one training never used)")] = 1000,
    workers: Annotated[int, typer.Option(help="Meta-World evaluation processes")] = 2,
    ur5e: Annotated[
        bool, typer.Option(help="measure Table IV on the simulated UR5e (minutes per task)")
    ] = True,
) -> None:
    """Release a finished run's policy as policies/NAME: the checkpoint, the run's records, and
    a model card with its success measured afresh in Meta-World and (Table IV) on the simulated
    UR5e, every failure with its cause."""
    import shlex

    from ecd_robot.release import check_release_target
    from ecd_robot.release import release as release_policy

    check_release_target(run, name, out)  # refused before minutes of evaluation
    command = "ecd release " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    target = release_policy(run, name, out, episodes=episodes, seed=seed, workers=workers,
                            ur5e=ur5e, command=command, on_episode=_print_episode)  # fmt: skip
    console.print((target / "README.md").read_text(), markup=False, highlight=False)
    console.print(f"released: {target}")


# --------------------------------------------------------------------------- sweep
def _sweep_table(plans: list, rows: dict, states: dict) -> Table:
    from ecd_robot.envs import resolve_sequence
    from ecd_robot.experiments.sweep import FIRST_TASK_KEPT

    table = Table(title="sweep", title_justify="left")
    for column in ("run", "state", "task", "step", "steps/s", "mean success"):
        table.add_column(column, justify="left" if column in ("run", "state") else "right")
    total = done = 0
    for plan in plans:
        name = plan.run.name
        tasks = 1 if plan.first_task_only else len(resolve_sequence(plan.run.config.sequence))
        steps = plan.run.config.steps_per_task * tasks
        row = rows.get(name, {})
        state = states.get(name, plan.status)
        step = steps if state in ("finished", FIRST_TASK_KEPT) else row.get("global_step", 0)
        # A run planned to branch starts at its trunk's end of the first task: the caption
        # counts the steps the sweep trains, so those shared steps count once (the trunk's).
        shared = plan.run.config.steps_per_task if plan.trunk is not None else 0
        total += steps - shared
        done += max(step - shared, 0)
        success = row.get("mean_success")
        table.add_row(
            name,
            state,
            row.get("task", "—"),
            f"{step:,}/{steps:,}",
            f"{row['steps_per_s']:.0f}" if "steps_per_s" in row else "—",
            "—" if success is None else f"{success:.2f}",
        )
    share = 100 * done / max(total, 1)
    table.caption = f"all runs: {done:,}/{total:,} env steps to train ({share:.1f}%)"
    return table


class _SweepLog:
    """Sweep progress for a log file (no live display): state changes and a periodic table."""

    def __init__(self, plans: list, every_s: float = 60.0) -> None:
        self.plans, self.every_s = plans, every_s
        self.states: dict[str, str] = {}
        self.last = time.monotonic()

    def __call__(self, rows: dict, states: dict) -> None:
        stamp = time.strftime("%H:%M:%S")
        for name, state in states.items():
            if self.states.get(name) != state:
                console.print(f"{stamp} {name}: {state}", highlight=False)
        self.states = dict(states)
        if time.monotonic() - self.last >= self.every_s:
            self.last = time.monotonic()
            console.print(_sweep_table(self.plans, rows, states))


@app.command()
@handle_errors
def sweep(
    spec_file: Annotated[
        Optional[str],  # noqa: UP045
        typer.Argument(help="sweep YAML file, or a preset (cw10-references)"),
    ] = None,
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="sweep directory (default: the file's `out`, else runs/sweeps/NAME)"),
    ] = None,
    grid: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option(help="FIELD=V1,V2,…: one grid axis; repeatable (adds to the file's grid)"),
    ] = None,
    set_field: Annotated[
        Optional[list[str]],  # noqa: UP045
        typer.Option("--set", help="FIELD=VALUE for every run; repeatable (over the file's base)"),
    ] = None,
    name: Annotated[
        Optional[str], typer.Option(help="sweep name (without a file)")  # noqa: UP045
    ] = None,
    address: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(help="an existing Ray cluster (HOST:PORT or ray://HOST:PORT); default local"),
    ] = None,
    cpus_per_run: Annotated[
        Optional[float], typer.Option(help="CPUs Ray reserves per run")  # noqa: UP045
    ] = None,
    gpus_per_run: Annotated[
        Optional[float], typer.Option(help="GPUs Ray reserves per run")  # noqa: UP045
    ] = None,
    max_concurrent: Annotated[
        Optional[int], typer.Option(help="runs training at once (default: as resources allow)")  # noqa: UP045
    ] = None,
    num_cpus: Annotated[
        Optional[int], typer.Option(help="local Ray only: CPUs it may use (default: all)")  # noqa: UP045
    ] = None,
    records: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            help="directory (to commit) that receives each finished run's config, metrics and "
            "summary; runs recorded there as finished are not run again (default: the file's "
            "`records`)"
        ),
    ] = None,
    dry_run: Annotated[bool, typer.Option(help="print the plan, start nothing")] = False,
) -> None:
    """Run a grid of training runs on Ray; running it again resumes it."""
    from ecd_robot.experiments.sweep import (
        check_address,
        check_devices,
        plan_sweep,
        run_sweep,
    )
    from ecd_robot.experiments.sweep_spec import (
        Resources,
        expand,
        load_spec,
        parse_spec,
        spec_from_flags,
    )

    if spec_file is None and not grid and not set_field:
        raise ConfigError("give a sweep file (or preset), or --grid/--set flags")
    if spec_file is not None:
        spec = load_spec(Path(spec_file))
        extra = spec_from_flags(spec.name, spec.base, grid or [], set_field or [], check=False)
        # One check of the merged spec: a flag's axis replaces the file's axis of that field.
        spec = parse_spec(
            {**spec.to_dict(), "base": extra.base, "grid": {**spec.grid, **extra.grid}}, spec.name
        )
    else:
        spec = spec_from_flags(name or "sweep", {}, grid or [], set_field or [])
    if name is not None:
        spec.name = name
    spec.resources = Resources(
        cpus=spec.resources.cpus if cpus_per_run is None else cpus_per_run,
        gpus=spec.resources.gpus if gpus_per_run is None else gpus_per_run,
    )
    spec.resources.validate()
    if max_concurrent is not None:
        spec.max_concurrent = max_concurrent
    if address is not None and num_cpus is not None:
        raise ConfigError(
            "--num-cpus sizes a local Ray instance; a cluster (--address) has its own"
        )
    if address is not None:
        check_address(address)  # before anything is written or started
    out = (out or Path(spec.out or Path("runs") / "sweeps" / spec.name)).resolve()
    output_dir(out, "sweep directory")
    records_dir = records if records is not None else spec.records
    records_dir = None if records_dir is None else Path(records_dir).resolve()
    if records_dir is not None:
        output_dir(records_dir, "records directory")
    runs = expand(spec)
    check_devices(spec, runs)
    plans = plan_sweep(spec, runs, out, records_dir)
    own = [p for p in plans if not p.first_task_only]  # the rest learn a trunk's first task again
    counts = {s: sum(p.status == s for p in own) for s in ("finished", "resume", "new")}
    in_records = sum(p.in_records for p in own)
    again = sum(p.first_task_only and p.status != "finished" for p in plans)
    console.print(
        f"sweep {spec.name}: {len(own)} runs in {out} — {counts['new']} new, "
        f"{counts['resume']} to resume, {counts['finished']} finished"
        + (f" ({in_records} by the records in {records_dir})" if records_dir else "")
        + (
            f"; {again} finished trunks' first tasks to learn again for their branches"
            if again
            else ""
        )
    )
    if dry_run:
        for plan in plans:
            status = "recorded" if plan.in_records else plan.status
            branch = f"  (branches from {plan.trunk.run.name})" if plan.trunk else ""
            console.print(f"  {status:>8}  {plan.run.name}{branch}", highlight=False)
        return
    init = {} if address is not None or num_cpus is None else {"num_cpus": num_cpus}
    if console.is_terminal:
        from rich.live import Live

        with Live(_sweep_table(plans, {}, {}), console=console, refresh_per_second=1) as live:
            outcome = run_sweep(
                spec,
                plans,
                address,
                on_progress=lambda rows, states: live.update(_sweep_table(plans, rows, states)),
                ray_init_kwargs=init,
                records=records_dir,
            )
    else:  # a log file: one line per state change, the whole table every minute
        outcome = run_sweep(
            spec, plans, address, _SweepLog(plans), ray_init_kwargs=init, records=records_dir
        )
    console.print()
    console.print(
        f"finished {len(outcome.finished)}, already done {len(outcome.skipped)}, "
        f"interrupted {len(outcome.interrupted)}, failed {len(outcome.failed)}"
    )
    for run_name, error in outcome.failed.items():
        err_console.print(f"[red]failed[/red] {run_name}: {escape(error)}", highlight=False)
    if outcome.interrupted:
        err_console.print("[yellow]interrupted; run the same command again to resume[/yellow]")
        raise typer.Exit(130)
    if outcome.failed:
        raise typer.Exit(1)
    if records_dir is not None:
        console.print(f"finished runs' records are in {records_dir}: commit them")
    reported = records_dir if records_dir is not None else out
    console.print(f"report it with: ecd report {reported} --out {reported / 'report'}")


# --------------------------------------------------------------------------- report
@app.command()
@handle_errors
def report(
    paths: Annotated[
        list[Path],
        typer.Argument(help="run or sweep directories, folders of runs, or benchmark .jsonl rows"),
    ],
    out: Annotated[Path, typer.Option(help="directory for report.md, CSV tables and PNGs")],
    title: Annotated[
        Optional[str], typer.Option(help="the report's heading")  # noqa: UP045
    ] = None,
    include_unfinished: Annotated[
        bool, typer.Option(help="also report runs found in folders that have not finished")
    ] = False,
) -> None:
    """Tables (Markdown + CSV, 90% bootstrap intervals) and figures from run directories.

    Rows files (.jsonl) of bench/distill_fidelity.py or bench/continual_bc.py are rendered too.
    """
    from ecd_robot.experiments.bench_report import build_bench_report
    from ecd_robot.experiments.report import build_report

    rows_files = [p for p in paths if p.suffix == ".jsonl"]
    if rows_files and len(rows_files) != len(paths):
        raise ConfigError("give either run/sweep directories or benchmark .jsonl rows, not both")
    output_dir(out)
    if rows_files:
        files = build_bench_report(rows_files, out)
    else:
        files = build_report(paths, out, title, include_unfinished).files
    for path in files:
        console.print(f"written: {path}", highlight=False)


# --------------------------------------------------------------------------- summary / tasks
@app.command()
@handle_errors
def summary(
    run_path: Annotated[Path, typer.Argument(help="run directory")],
    reference: Annotated[
        Optional[list[Path]],  # noqa: UP045
        typer.Option(help="single-task reference run(s) for forward transfer; repeatable"),
    ] = None,
) -> None:
    """Recompute and print a run's Continual World metrics (forward transfer with references)."""
    from ecd_robot.continual.metrics import summarize_run

    _print_summary(summarize_run(run_path, reference))


@app.command()
@handle_errors
def plot(
    run_path: Annotated[Path, typer.Argument(help="run directory")],
    out: Annotated[
        Optional[Path], typer.Option(help="PNG path (default RUN/success.png)")  # noqa: UP045
    ] = None,
) -> None:
    """Plot a run's per-task success curves (the paper's Fig. 5 layout) as PNG."""
    from ecd_robot.continual.curves import plot_success_curves
    from ecd_robot.continual.run_dir import RunDir

    run = RunDir.open(run_path)
    record = run.read_record()
    rows = run.read_metrics()
    if not rows:
        raise ConfigError(f"{run_path} has no evaluations yet (metrics.jsonl is empty)")
    config = record["config"]
    title = f"{config['method']} · {config['sequence']} · seed {config['seed']}"
    out = output_file(out or run.path / "success.png", suffix=".png")
    path = plot_success_curves(rows, record["tasks"], config["steps_per_task"], out, title)
    console.print(f"written: {path}")


@app.command()
@handle_errors
def collect(
    task: Annotated[str, typer.Option(help="Meta-World v3 task name, e.g. hammer-v3")],
    episodes: Annotated[int, typer.Option(help="200-step episodes to record")] = 100,
    noise: Annotated[float, typer.Option(help="std of Gaussian noise added to actions")] = 0.0,
    seed: Annotated[int, typer.Option(help="seed of resets and noise")] = 0,
    obs_layout: Annotated[str, typer.Option(help="cw12 or full39")] = "cw12",
    out: Annotated[
        Optional[Path], typer.Option(help="dataset file (default data/TASK-sSEED.npz)")  # noqa: UP045
    ] = None,
) -> None:
    """Record transitions of Meta-World's scripted expert for a task (offline studies)."""
    from ecd_robot.envs import observation_dim, validate_task_name
    from ecd_robot.envs.expert import collect_expert_data

    validate_task_name(task)
    observation_dim(obs_layout)
    path = out or Path("data") / f"{task}-s{seed}.npz"
    if path.exists():
        raise ConfigError(f"{path} exists; choose another --out (datasets are never overwritten)")
    output_file(path)
    started = time.perf_counter()
    data = collect_expert_data(task, episodes, noise, seed, obs_layout)
    data.save(path)
    console.print(
        f"{len(data):,} transitions from {episodes} episodes of {task} "
        f"(expert success {data.success_rate:.2f}, noise {noise}) in "
        f"{time.perf_counter() - started:.1f} s → {path}"
    )


@app.command()
@handle_errors
def distill(
    source: Annotated[Path, typer.Argument(help="expert dataset (.npz) or a run's buffer.npz")],
    out: Annotated[Path, typer.Option(help="where to write the distilled set (.npz)")],
    size: Annotated[int, typer.Option(help="distilled state-action pairs")] = 1000,
    frechet_weight: Annotated[float, typer.Option(help="weight of the Frechet term")] = 1.0,
    iterations: Annotated[int, typer.Option(help="outer optimisation steps")] = 500,
    seed: Annotated[int, typer.Option(help="seed of kernels, batches and init")] = 0,
    init: Annotated[str, typer.Option(help="random (paper) or subset")] = "random",
    krr_reduction: Annotated[
        str, typer.Option(help="Eq. 1 as half the sum over source rows (paper) or the mean")
    ] = "sum",
    task_index: Annotated[
        Optional[int], typer.Option(help="buffer source: which task's rows")  # noqa: UP045
    ] = None,
    rule: Annotated[
        str,
        typer.Option(
            help="krr (the paper's Eqs. 1-5), mtt (trajectory matching) or ofss (the real "
            "data's validation loss through unrolled training)"
        ),
    ] = "krr",
    ofss_reset_every: Annotated[
        Optional[int],  # noqa: UP045
        typer.Option(
            help="ofss: iterations one inner network trains through before a fresh "
            f"one (default {OFSS_RESET_EVERY}; 1: a fresh network every iteration)"
        ),
    ] = None,
) -> None:
    """Distill a task's experience into a small synthetic set (KRR + Frechet, Eqs. 1-5, or an
    unrolled-training rule: --rule mtt / ofss)."""
    import torch

    from ecd_robot.distill.experience import DistillConfig, distill_experience, load_source
    from ecd_robot.distill.unrolled import UNROLLED_RULES, UnrolledConfig, distill_unrolled

    rules = ("krr", *UNROLLED_RULES)
    if rule not in rules:
        raise UnknownNameError("distillation rule", rule, list(rules))
    if rule != "krr" and (frechet_weight != 1.0 or krr_reduction != "sum"):
        raise ConfigError("--frechet-weight and --krr-reduction belong to --rule krr")
    if rule != "ofss" and ofss_reset_every is not None:
        raise ConfigError("--ofss-reset-every belongs to --rule ofss")
    if out.exists():
        raise ConfigError(f"{out} exists; choose another --out")
    output_file(out)
    obs, action, described = load_source(source, task_index)
    torch.set_num_threads(1)  # measured: small float64 solves are fastest single-threaded
    if rule != "krr":
        ucfg = UnrolledConfig(rule=rule, size=size, iterations=iterations, seed=seed, init=init)
        if ofss_reset_every is not None:
            ucfg.inner_reset_every = ofss_reset_every
        result = distill_unrolled(obs, action, ucfg)
        result.log.update(described)
        result.save(out)
        first, last = result.log["initial"], result.log["final"]
        console.print(
            f"{len(obs):,} → {size} pairs by {rule} in {result.log['seconds']:.1f} s (best at "
            f"iteration {result.log['best_iteration']}); held-out cloning error "
            f"{first['val_mse']:.4f} → {last['val_mse']:.4f}; written {out}"
        )
        return
    cfg = DistillConfig(
        size=size, frechet_weight=frechet_weight, iterations=iterations, seed=seed, init=init,
        krr_reduction=krr_reduction,
    )  # fmt: skip

    def show(iteration: int, row: dict[str, float]) -> None:
        console.print(
            f"iter {iteration:>5} · krr {row['krr']:.4f} · frechet {row['frechet']:.3f} · "
            f"held-out krr {row['val_krr']:.4f}",
            highlight=False,
        )

    result = distill_experience(obs, action, cfg, progress=show)
    result.log.update(described)
    result.save(out)
    first, last = result.log["initial"], result.log["final"]
    console.print(
        f"{len(obs):,} → {size} pairs in {result.log['seconds']:.1f} s "
        f"(best at iteration {result.log['best_iteration']}); held-out KRR "
        f"{first['val_krr']:.4f} → {last['val_krr']:.4f}, Frechet "
        f"{first['val_frechet']:.3f} → {last['val_frechet']:.3f}; written {out}"
    )


@app.command("tasks")
def tasks_cmd() -> None:
    """List the named sequences, every Meta-World v3 task name and the UR5e model's tasks."""
    from ecd_robot.envs import NAMED_SEQUENCES, metaworld_task_names
    from ecd_robot.envs.task_names import ur5e_task_names

    for name, seq in NAMED_SEQUENCES.items():
        console.print(f"[bold]{name}[/bold] ({len(seq)}): {', '.join(seq[:10])}")
    console.print("[bold]Meta-World v3 tasks[/bold]: " + ", ".join(metaworld_task_names()))
    console.print("[bold]UR5e tasks[/bold] (the same tasks on the UR5e model, through the "
                  "deployment stack): " + ", ".join(ur5e_task_names()))  # fmt: skip


# Options that `deploy --hardware` and `calibrate --hardware` share.
RobotIpOption = Annotated[
    Optional[str], typer.Option(help="--hardware: the UR5e's IP address")  # noqa: UP045
]
CameraSourceOption = Annotated[
    str, typer.Option("--camera", help="--hardware: camera index or video/image source")
]
# A real camera's calibration is used only with the rig (words naming its mount) it was made for.
DEFAULT_RIG = "hardware camera"
RigOption = Annotated[
    str, typer.Option(help="--hardware: words naming the camera's mount, as at calibration")
]


@app.command()
@handle_errors
def deploy(
    task: Annotated[str, typer.Option(help="scene task, e.g. push-v3")],
    policy: Annotated[
        str,
        typer.Option(
            help="'scripted' (Meta-World's expert), a policy.pt, a run directory or a released "
            "policy (policies/NAME or NAME)"
        ),
    ],
    sim: Annotated[bool, typer.Option("--sim", help="the simulated UR5e")] = False,
    hardware: Annotated[
        bool, typer.Option("--hardware", help="the real UR5e (--robot-ip) and camera (--camera)")
    ] = False,
    robot_ip: RobotIpOption = None,
    camera_source: CameraSourceOption = "0",
    rig: RigOption = DEFAULT_RIG,
    live: Annotated[
        bool, typer.Option(help="--hardware: send commands to the arm (default: dry run)")
    ] = False,
    yes: Annotated[
        bool, typer.Option("--yes", help="--hardware: no confirmation or reset prompts")
    ] = False,
    episodes: Annotated[int, typer.Option(help="episodes, seeds seed..seed+episodes-1")] = 1,
    seed: Annotated[int, typer.Option(help="first episode seed")] = 0,
    max_steps: Annotated[int, typer.Option(help="policy steps per episode")] = 200,
    policy_hz: Annotated[float, typer.Option(help="policy rate (one Meta-World step each)")] = 10.0,
    calibration: CalibrationOption = None,
    ground_truth_calibration: GroundTruthOption = False,
    compare: Annotated[bool, typer.Option(help="also run the policy in Meta-World itself")] = False,
    json_out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--json", help="write the results here"),
    ] = None,
    record_dir: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="where each episode's MCAP goes (default recordings/<time>-<task>/)"),
    ] = None,
    no_record: Annotated[bool, typer.Option("--no-record", help="record nothing")] = False,
    press_limit: Annotated[
        Optional[float],  # noqa: UP045
        typer.Option(
            help="N the tool may press down (its measured force) before the control stack "
            "yields, holding the press there; off by default (README: Deployment)"
        ),
    ] = None,
) -> None:
    """Run a policy on the UR5e through the full pipeline: camera, ArUco perception, 12-D
    observation, policy, action adapter, IK, ruckig, safety, driver. Every episode is recorded
    to MCAP (Foxglove and Rerun open the files; `ecd_robot.recording.load_episode` reads them)."""
    from ecd_robot.deploy.policies import open_policy
    from ecd_robot.deploy.sim import default_record_dir, deployment_camera, ur5e_sim_table

    if sim == hardware:
        raise EcdError("choose one of --sim (the simulated UR5e) and --hardware (the real one)")
    record_dir = None if no_record else record_dir or default_record_dir(task)
    if json_out is not None:
        output_file(json_out, "--json")
    if record_dir is not None:
        output_dir(record_dir, "--record-dir")
    if hardware:
        _deploy_hardware(task, policy, robot_ip, camera_source, calibration, rig, live, yes,
                         episodes, max_steps, policy_hz, json_out, record_dir,
                         press_limit)  # fmt: skip
        return
    chosen = open_policy(policy)
    act = chosen.head(task)
    camera = deployment_camera(task, calibration, ground_truth_calibration)
    seeds = list(range(seed, seed + episodes))
    record = ur5e_sim_table(
        task, act, seeds, camera=camera, compare=compare, max_steps=max_steps,
        policy_hz=policy_hz, on_episode=_print_episode, record_dir=record_dir,
        policy_info=chosen.info, press_limit=press_limit,
    )  # fmt: skip
    if record_dir is not None:
        console.print(f"recordings: {record_dir}/ (MCAP: Foxglove and Rerun open them)")
    record["summary"]["policy"] = policy
    _print_ur5e_table([record["summary"]])
    if json_out is not None:
        write_text_safely(json_out, json.dumps(record, indent=2))


DEMO_POLICY = "cw10-ecd"  # the released policy `make demo` shows (policies/NAME)


@app.command()
@handle_errors
def demo(
    policy: Annotated[str, typer.Option(help="a released policy (name or folder) or a run")] = (
        DEMO_POLICY
    ),
    tasks: Annotated[str, typer.Option(help="comma-separated tasks with a UR5e scene")] = (
        "push-v3,hammer-v3"
    ),
    episodes: Annotated[int, typer.Option(help="episodes per task")] = 2,
    seed: Annotated[int, typer.Option(help="first episode seed")] = 2000,
    max_steps: Annotated[int, typer.Option(help="policy steps per episode")] = 200,
    record_dir: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(help="where the MCAP recordings go (default recordings/<time>-demo/)"),
    ] = None,
) -> None:
    """The product at work: a released continual policy on the simulated UR5e (rendered camera,
    ArUco, IK, ruckig, safety), every episode recorded to MCAP, then the success table and the
    `ecd view` command that opens the recordings."""
    from ecd_robot.deploy.table_iv import plan_table_iv, run_table_iv

    chosen = [t.strip() for t in tasks.split(",") if t.strip()]
    if not chosen:
        raise ConfigError("--tasks is empty; give e.g. push-v3,hammer-v3")
    plan = plan_table_iv(policy, tasks=chosen)  # every task, head and calibration checked first
    record_dir = record_dir or Path("recordings") / f"{time.strftime('%Y%m%d-%H%M%S')}-demo"
    output_dir(record_dir, "--record-dir")
    console.print(
        f"policy {plan.policy.name} on the simulated UR5e, {episodes} episode(s) per task"
    )
    result = run_table_iv(
        plan, list(range(seed, seed + episodes)), compare=False, max_steps=max_steps,
        record_dir=record_dir, on_task=lambda task: console.print(f"[bold]{task}[/bold]"),
        on_episode=_print_episode,
    )  # fmt: skip
    summaries = [r["summary"] for r in result["tasks"]]
    _print_ur5e_table(summaries)
    console.print(f"recordings: {record_dir}/")
    ecd = sys.argv[0] if Path(sys.argv[0]).name == "ecd" else "ecd"  # e.g. .venv/bin/ecd
    console.print(f"open them in a browser:  {ecd} view {record_dir}", highlight=False)


def _deploy_hardware(
    task: str,
    policy: str,
    robot_ip: str | None,
    camera_source: str,
    calibration: Path | None,
    rig: str,
    live: bool,
    yes: bool,
    episodes: int,
    max_steps: int,
    policy_hz: float,
    json_out: Path | None,
    record_dir: Path | None,
    press_limit: float | None,
) -> None:
    """`ecd deploy --hardware`: the real UR5e and camera, dry run unless --live."""
    from ecd_robot.deploy.hardware import hardware_camera, hardware_episodes
    from ecd_robot.deploy.policies import open_policy

    if robot_ip is None:
        raise EcdError("--hardware needs --robot-ip (the UR5e's address)")
    camera = hardware_camera(calibration, rig)
    chosen = open_policy(policy)
    act = chosen.head(task)
    if live and not yes:
        typer.confirm(f"This moves the real robot at {robot_ip}. Continue?", abort=True)

    def between_episodes(episode: int) -> None:
        if not yes:
            typer.prompt("reset the scene, then press Enter", default="", show_default=False)

    def print_row(row: dict) -> None:
        mode = "live" if live else "dry run: nothing sent"
        console.print(
            f"episode {row['episode']}: {row['steps']} steps ({row['ended_by']}, {mode}), "
            f"perception {row['perception_ms']:.1f} ms/frame"
            + (f", stops: {', '.join(row['stops'])}" if row["stops"] else "")
        )

    rows = hardware_episodes(
        task, act, robot_ip=robot_ip, camera_source=camera_source, calibration=camera,
        live=live, episodes=episodes, max_steps=max_steps, policy_hz=policy_hz,
        record_dir=record_dir, press_limit=press_limit,
        policy_info={**chosen.info, "robot_ip": robot_ip, "rig": rig},
        between_episodes=between_episodes, on_episode=print_row,
    )  # fmt: skip
    if json_out is not None:
        record = {"task": task, "policy": policy, "robot_ip": robot_ip, "episodes": rows}
        write_text_safely(json_out, json.dumps(record, indent=2))


@app.command()
@handle_errors
def robustness(
    policy: Annotated[
        str, typer.Argument(help="run directory, policy.pt, released policy, or 'scripted'")
    ],
    out: Annotated[Path, typer.Option(help="report directory (re-run it to continue a grid)")],
    grid: Annotated[
        Optional[str],  # noqa: UP045
        typer.Option(
            help="NAME=M1:M2:...,NAME=... (default: every perturbation at 2-4 magnitudes; "
            "see README)"
        ),
    ] = None,
    tasks: Annotated[
        Optional[str], typer.Option(help="comma-separated subset of the Table IV tasks")  # noqa: UP045
    ] = None,
    episodes: Annotated[int, typer.Option(help="episodes per cell (seeds seed..)")] = 10,
    seed: Annotated[int, typer.Option(help="first episode seed")] = 5000,
    workers: Annotated[int, typer.Option(help="episode processes (0: in-process)")] = 2,
    calibration: CalibrationOption = None,
    ground_truth_calibration: GroundTruthOption = False,
    report_only: Annotated[
        bool, typer.Option(help="run nothing: the report of the cells finished so far")
    ] = False,
) -> None:
    """Success on the simulated UR5e under a grid of perturbation magnitudes: a table, plots,
    failure causes and the magnitude at which success halves (deploy/randomize.py)."""
    from ecd_robot.deploy.table_iv import plan_table_iv
    from ecd_robot.experiments import robustness as rb

    chosen = tuple(t.strip() for t in tasks.split(",")) if tasks else rb.TABLE_IV_TASKS
    cells = rb.plan_cells(rb.parse_grid(grid), chosen)
    # Everything refusable is refused here, before any episode: the policy, its heads, the
    # calibrations and the output directory.
    plan = plan_table_iv(policy, None, list(chosen), calibration, ground_truth_calibration)
    output_dir(out, create=True)
    seeds = list(range(seed, seed + episodes))

    def progress(row: dict, done: int, total: int) -> None:
        what = (
            "nominal"
            if row["perturbation"] is None
            else f"{row['perturbation']}={row['magnitude']:g}"
        )
        console.print(f"[{done}/{total}] {what} {row['task']}: success {row['success']:.2f}")

    rows = rb.run_grid(
        policy, plan.policy.info, cells, seeds, out, workers=workers, calibration=calibration,
        ground_truth=ground_truth_calibration, on_cell=progress, run=not report_only,
    )  # fmt: skip
    header = (f"# Robustness of {plan.policy.name} on the simulated UR5e\n\n{episodes} episodes "
              f"per cell, seeds {seeds[0]}..{seeds[-1]}, tasks {', '.join(chosen)}.")  # fmt: skip
    meta = {"policy": plan.policy.name, **plan.policy.info, "seeds": seeds,
            "tasks": list(chosen), "provenance": provenance()}  # fmt: skip
    summary = rb.write_report(rows, chosen, out, header, meta)
    for name, p in summary["perturbations"].items():
        where = rb.halves_text(p["half_at"], p["magnitudes"][-1])
        console.print(f"{name}: mean success halves at {where} {p['unit']}")
    console.print(f"written: {out / 'robustness.md'}, robustness.json, robustness-*.png")


@app.command()
@handle_errors
def identify(
    recordings: Annotated[list[Path], typer.Argument(help="recorded episodes (.mcap)")],
    out: Annotated[
        Path, typer.Option(help="where to write the estimates (JSON; --randomize reads it)")
    ] = Path("identified.json"),
    policy_hz: Annotated[float, typer.Option(help="the recorded loop's policy rate")] = 10.0,
) -> None:
    """Estimate the servo lag, command and observation latencies and the camera's frame rate
    and jitter from recorded episodes; write them as a randomisation the simulation reads."""
    from ecd_robot.deploy.identify import identify as estimate

    out = output_file(out, suffix=".json")
    result = estimate(list(recordings), policy_hz)
    table = Table("quantity", "estimate", "standard error", "from")
    for name, e in result["estimates"].items():
        stderr = "-" if math.isnan(e["stderr"]) else f"{e['stderr']:.4g}"  # one recording
        table.add_row(name, f"{e['value']:.4g} {e['unit']}", stderr, f"{e['n']} values")
    console.print(table)
    write_text_safely(out, json.dumps(result, indent=2) + "\n")
    spec = ",".join(f"{k}={v:g}" for k, v in result["randomize"].items())
    console.print(f"written: {out}; simulate this arm with --randomize {out} (= {spec})")


def _print_episode(row: dict) -> None:
    console.print(
        f"seed {row['seed']}: {'success' if row['success'] else 'failure'} after {row['steps']} "
        f"steps ({row['ended_by']}), object {100 * row['final_distance_m']:.1f} cm from the "
        f"goal, perception {row['perception_ms']:.1f} ms/frame"
        + (f", stops: {', '.join(row['stops'])}" if row["stops"] else "")
    )
    if row.get("recording_dropped"):
        console.print(f"  its recording dropped {row['recording_dropped']} messages (queue full)")


def _print_ur5e_table(summaries: list[dict], randomize: str | None = None) -> None:
    columns = ["task", "UR5e (sim) success"]
    if randomize:
        columns.append(f"UR5e (sim) {randomize}")
    table = Table(*columns, "Meta-World success", "ratio", "episodes")
    for s in summaries:
        metaworld = s.get("metaworld_success")
        ratio = "-" if not metaworld else f"{s['ur5e_sim_success'] / metaworld:.2f}"
        perturbed = [f"{s['ur5e_sim_randomized_success']:.2f}"] if randomize else []
        table.add_row(
            s["task"], f"{s['ur5e_sim_success']:.2f}", *perturbed,
            "-" if metaworld is None else f"{metaworld:.2f}", ratio, str(s["episodes"]),
        )  # fmt: skip
    console.print(table)


@app.command()
@handle_errors
def calibrate(
    sim: Annotated[
        bool, typer.Option("--sim", help="calibrate the simulated scene camera")
    ] = False,
    hardware: Annotated[
        bool,
        typer.Option("--hardware", help="calibrate a real camera, board held by the real arm"),
    ] = False,
    task: Annotated[str, typer.Option(help="--sim: the scene to calibrate in")] = "push-v3",
    views: Annotated[int, typer.Option(help="board views")] = 25,
    seed: Annotated[int, typer.Option(help="--sim: seed of the arm configurations")] = 0,
    robot_ip: RobotIpOption = None,
    camera_source: CameraSourceOption = "0",
    rig: RigOption = DEFAULT_RIG,
    yes: Annotated[
        bool, typer.Option("--yes", help="--hardware: take views without prompting")
    ] = False,
    out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option(
            help="calibration YAML to write (default: <rig>.yaml in $ECD_CALIBRATION_DIR or "
            "calibration/)"
        ),
    ] = None,
) -> None:
    """Camera intrinsics (ChArUco) and eye-to-hand extrinsics (board held by the gripper): for
    the camera rig of `--task`'s scene (--sim), or a real camera (--hardware), where the
    operator moves the arm by hand (freedrive or pendant) to each view and ecd sends no motion."""
    from ecd_robot.perception.calibration import extrinsic_error, save_if_accepted

    if sim == hardware:
        raise EcdError("choose one of --sim and --hardware")
    if hardware:
        from ecd_robot.deploy.hardware import calibrate_hardware, hardware_calibration_path

        out = output_file(out or hardware_calibration_path())  # before the operator takes any view

        def before_each(i: int) -> None:
            if not yes:
                typer.prompt(f"view {i + 1}/{views}: move the arm (freedrive) so the camera sees "
                             "the whole board, at a new angle; then press Enter", default="",
                             show_default=False)  # fmt: skip

        result = calibrate_hardware(robot_ip, camera_source, views, rig, before_each)
        console.print(
            f"{result.views_used}/{views} views used; reprojection RMS "
            f"{result.reprojection_rms_px:.3f} px"
        )
        save_if_accepted(result, out)
        console.print(f"saved {out} (rig {rig!r})")
        return
    from ecd_robot.deploy.sim_calibration import calibrate_sim
    from ecd_robot.world.tasks import task_scene

    rig_spec = task_scene(task).camera
    out = output_file(out or rig_spec.calibration_output)
    result, truth = calibrate_sim(task, views, seed)
    position, rotation = extrinsic_error(result.camera, truth)
    focal = abs(result.camera.K[0, 0] - truth.K[0, 0])
    console.print(
        f"{result.views_used}/{views} views used; reprojection RMS {result.reprojection_rms_px:.3f}"
        f" px; against the true camera: T_base_cam {1000 * position:.2f} mm, {rotation:.3f} deg, "
        f"focal length {focal:.2f} px"
    )
    save_if_accepted(result, out, truth)
    console.print(f"saved {out} (rig {rig_spec.name})")


@app.command()
@handle_errors
def view(
    paths: Annotated[list[Path], typer.Argument(help="recordings, their directories, or runs")],
    port: Annotated[int, typer.Option(help="port to serve on (the next free one if taken)")] = 8080,
    host: Annotated[str, typer.Option(help="address to listen on")] = "127.0.0.1",
) -> None:
    """Browse recorded episodes (and training runs' success curves) in a web viewer."""
    from ecd_robot.viewer.app import RolloutViewer

    viewer = RolloutViewer(paths, host=host, port=port)
    if viewer.port != port and port != 0:
        console.print(f"port {port} is taken; serving on {viewer.port} instead")
    console.print(
        f"ecd view: {len(viewer.recordings)} recordings, {len(viewer.runs)} runs at "
        f"http://{host}:{viewer.port}  (Ctrl-C to stop)"
    )
    for path, problems in viewer.problems.items():
        for problem in problems:
            console.print(f"  {path}: {problem}", markup=False, highlight=False)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        viewer.close()


@app.command()
@handle_errors
def markers(
    task: Annotated[str, typer.Option(help="scene task whose markers to print, e.g. push-v3")],
    out: Annotated[Path, typer.Option(help="directory for the PNGs and markers.md")] = Path(
        "markers"
    ),
    dpi: Annotated[int, typer.Option(help="printer resolution the PNGs are sized for")] = 300,
) -> None:
    """Printable ArUco markers for the real objects of a task, at true size, with where each
    goes (object, face, position) in markers.md."""
    from ecd_robot.world.marker_sheet import write_marker_sheets

    output_dir(out)
    for printed in write_marker_sheets(task, out, dpi):
        console.print(
            f"id {printed.marker_id}: {printed.path} (square {printed.square_mm:.1f} mm) — "
            f"{printed.where}",
            markup=False, highlight=False,
        )  # fmt: skip
    console.print(f"where each goes: {out / 'markers.md'}")


# --------------------------------------------------------------------------- robot
robot_app = typer.Typer(no_args_is_help=True, help="The UR5e model and control stack.")
app.add_typer(robot_app, name="robot")


@robot_app.command("check")
@handle_errors
def robot_check(
    samples: Annotated[
        int, typer.Option(help="random configurations for the FK cross-check")
    ] = 1000,
    ik_targets: Annotated[
        int, typer.Option(help="random workspace targets for the IK round trip")
    ] = 100,
    json_out: Annotated[
        Optional[Path],  # noqa: UP045
        typer.Option("--json", help="also write the report here"),
    ] = None,
) -> None:
    """Model summary, FK cross-check (MJCF / URDF / DH), IK round trip and loop timing (sim)."""
    from ecd_robot.control.check import robot_check as check_robot

    if json_out is not None:
        output_file(json_out, "--json")
    check = check_robot(samples, ik_targets)
    summary, fk, ik, loop = check.model, check.fk, check.ik, check.loop
    console.print(f"[bold]model[/bold] {summary['model']}: {summary['bodies']} bodies, "
                  f"arm {summary['arm_mass_kg']} kg, TCP {summary['tcp_offset_m']} m past tool0, "
                  f"home TCP {summary['home_tcp_m']} m")  # fmt: skip
    table = Table("FK pair", "max position error (mm)", "max rotation error (deg)")
    for key in fk.max_position_mm:
        table.add_row(key, f"{fk.max_position_mm[key]:.2e}", f"{fk.max_rotation_deg[key]:.2e}")
    console.print(table)
    limits = "kept" if ik["within_joint_limits"] else "VIOLATED"
    console.print(
        f"[bold]IK[/bold] {ik['targets']} workspace targets: max error "
        f"{ik['max_error_mm']:.3f} mm, median {ik['median_error_mm']:.3f} mm, joint limits {limits}"
    )
    timing = loop["timing"]
    console.print(
        f"[bold]loop[/bold] (sim, 0.1 m/s move): 500 Hz path p50/p99/max "
        f"{timing['servo_path']['p50_ms']:.3f}/{timing['servo_path']['p99_ms']:.3f}/"
        f"{timing['servo_path']['max_ms']:.3f} ms, IK {timing['ik']['p50_ms']:.3f}/"
        f"{timing['ik']['p99_ms']:.3f}/{timing['ik']['max_ms']:.3f} ms; TCP tracking "
        f"{loop['tcp_error_at_rest_mm']:.3f} mm at rest, "
        f"{loop['tcp_error_moving_max_mm']:.2f} mm moving"
    )
    if json_out is not None:
        write_text_safely(json_out, json.dumps(check.report(), indent=2))
    if check.failure is not None:
        raise EcdError(f"robot check failed: {check.failure}")
    console.print("[green]robot check passed[/green]")


@robot_app.command("jog")
@handle_errors
def robot_jog(
    x: Annotated[float, typer.Option(help="TCP x in the robot base frame (m)")],
    y: Annotated[float, typer.Option(help="TCP y (m)")],
    z: Annotated[float, typer.Option(help="TCP z (m)")],
    relative: Annotated[
        bool, typer.Option(help="x, y, z are an offset from the current TCP")
    ] = False,
    robot_ip: Annotated[
        Optional[str],  # noqa: UP045 - typer needs Optional here
        typer.Option("--robot-ip", help="the real UR5e's IP; without it: simulation"),
    ] = None,
    live: Annotated[
        bool, typer.Option(help="real arm only: send commands (default: dry run)")
    ] = False,
    yes: Annotated[
        bool, typer.Option("--yes", help="skip the confirmation before moving the real arm")
    ] = False,
    dry_run: Annotated[bool, typer.Option(help="compute and log, never send")] = False,
    timeout: Annotated[float, typer.Option(help="seconds before giving up")] = 20.0,
) -> None:
    """Move the TCP to a position through the full stack (safety, IK, ruckig, driver)."""
    import numpy as np

    if live and robot_ip is None:
        raise ConfigError("--live sends commands to the real arm: give its --robot-ip")

    from ecd_robot.control.jog import jog

    if robot_ip is None:
        from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver

        driver = MujocoUR5eDriver()
    else:
        from ecd_robot.drivers.rtde_driver import RtdeUR5eDriver

        dry_run = dry_run or not live
        if not dry_run and not yes:
            typer.confirm(f"This moves the real robot at {robot_ip}. Continue?", abort=True)
        driver = RtdeUR5eDriver(robot_ip)
    with driver:
        result = jog(driver, np.array([x, y, z]), relative=relative,
                     dry_run=dry_run, timeout=timeout)  # fmt: skip
    if result.dry_run:
        console.print(
            f"dry run (nothing sent): TCP stays at {np.round(result.final, 4)} m; the commands "
            f"computed end at {np.round(result.final_commanded, 4)} m (goal "
            f"{np.round(result.goal, 4)}), {result.seconds:.2f} s"
        )
    else:
        console.print(
            f"moved: TCP {np.round(result.start, 4)} -> {np.round(result.final, 4)} m, goal "
            f"{np.round(result.goal, 4)}, error {1000 * result.error:.2f} mm, "
            f"{result.seconds:.2f} s"
        )
    by_rule: dict[tuple[str, str], list] = {}
    for event in result.events:
        by_rule.setdefault((event.rule, event.action), []).append(event)
    for (rule, action), events in by_rule.items():
        console.print(
            f"  safety {action} ({rule}) x{len(events)}, first at {events[0].time:.3f} s: "
            f"{events[0].detail}",
            markup=False,
            highlight=False,
        )


@robot_app.command("emulate")
@handle_errors
def robot_emulate(
    host: Annotated[
        str, typer.Option(help="loopback address to serve on (any of 127.0.0.0/8)")
    ] = "127.0.0.1",
) -> None:
    """Serve an emulated UR controller (RTDE 30004, dashboard 29999, script ports 30001-30003)
    backed by the MuJoCo UR5e at 500 Hz, until Ctrl-C; point ur_rtde (or `--robot-ip`) at it."""
    import ipaddress

    from ecd_robot.emulator.__main__ import main as serve

    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False  # a name, e.g. localhost: give the address itself
    if not loopback:
        raise ConfigError(
            f"--host {host}: the emulator serves a loopback address only, given as an IP "
            "address (127.0.0.1 ... 127.255.255.254)"
        )
    try:
        serve([host])
    except OSError as exc:
        raise ConfigError(
            f"cannot serve on {host}: {exc.strerror or exc} (another emulator or a process "
            "holds a UR port there; choose another --host such as 127.0.0.2)"
        ) from exc


def main() -> None:  # pragma: no cover - console script entry
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
