"""`ecd robustness POLICY`: a policy's Table IV success on the simulated UR5e under a grid of
perturbation magnitudes (`deploy.randomize`), over the four Table IV tasks, with fixed seeds.

Every cell (perturbation, magnitude, task) is its episodes on the same seeds; the nominal cell
(no perturbation) is their reference. A cell's record is appended to `cells.jsonl` in the output
directory as it finishes, so an interrupted grid (Ctrl-C, a lost machine) continues where it
stopped when the same command runs again; cells of another policy or seed set are refused, not
mixed. At the end: `robustness.json` (every cell with its episodes' outcomes), `robustness.md`
(success per magnitude and task, failure causes, and the magnitude at which success halves),
and one plot per perturbation, success against magnitude.
"""

from __future__ import annotations

import json
import signal
from collections import Counter
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ecd_robot.config import provenance
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.outputs import output_dir, write_text_safely
from ecd_robot.world.perturbations import PERTURBATIONS, check_magnitude

TABLE_IV_TASKS = ("push-v3", "push-wall-v3", "shelf-place-v3", "hammer-v3")
# Magnitudes each perturbation is tried at by default: from about what a careful setup
# achieves to past where the experts are expected to fail.
DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "camera_position": (2.0, 5.0, 10.0, 20.0),
    "camera_rotation": (0.25, 0.5, 1.0, 2.0),
    "camera_focal": (0.005, 0.01, 0.02, 0.05),
    "marker_size": (0.01, 0.02, 0.05, 0.1),
    "lighting": (0.5, 0.8),
    "contrast": (0.5, 0.8),
    "pixel_noise": (10.0, 30.0),
    "dropout": (0.2, 0.5),
    "observation_latency": (0.1, 0.2, 0.3),
    "command_latency": (0.02, 0.05, 0.1),
    "servo_lag": (0.03, 0.1, 0.2),
    "object_mass": (0.5, 0.9),
    "friction": (0.5, 0.9),
    "table_height": (5.0, 10.0, 20.0),
}


@dataclass(frozen=True)
class Cell:
    perturbation: str | None  # None: the nominal cell
    magnitude: float
    task: str

    @property
    def key(self) -> tuple[str | None, float, str]:
        return (self.perturbation, self.magnitude, self.task)


def parse_grid(text: str | None) -> dict[str, tuple[float, ...]]:
    """`NAME=M1:M2:...,NAME=...` (every magnitude checked), or the default grid."""
    if not text:
        return DEFAULT_GRID
    grid: dict[str, tuple[float, ...]] = {}
    for part in text.split(","):
        name, sep, values = (s.strip() for s in part.partition("="))
        if not sep or not values:
            raise ConfigError(f"grid entry {part.strip()!r} needs magnitudes: NAME=M1:M2:...")
        if name not in PERTURBATIONS:
            raise UnknownNameError("randomisation", name, list(PERTURBATIONS))
        try:
            magnitudes = tuple(float(v) for v in values.split(":"))
        except ValueError:
            raise ConfigError(
                f"grid entry {name}: {values!r} is not numbers joined by ':'"
            ) from None
        grid[name] = tuple(check_magnitude(name, m) for m in magnitudes)
    return grid


def plan_cells(grid: dict[str, tuple[float, ...]], tasks: tuple[str, ...]) -> list[Cell]:
    cells = [Cell(None, 0.0, t) for t in tasks]
    return cells + [Cell(n, m, t) for n, ms in grid.items() for m in ms for t in tasks]


# -- one cell, in a worker process -------------------------------------------------------------
_POLICY_CACHE: dict = {}


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle


def run_cell(
    source: str, cell: Cell, seeds: list[int], calibration: Path | None, ground_truth: bool
) -> dict:
    """The cell's episodes (`deploy.sim.ur5e_sim_table`, no Meta-World column) as a record."""
    import torch

    from ecd_robot.deploy.sim import ur5e_sim_table
    from ecd_robot.deploy.table_iv import plan_table_iv

    torch.set_num_threads(1)
    if source not in _POLICY_CACHE:
        _POLICY_CACHE[source] = plan_table_iv(
            source, None, list(TABLE_IV_TASKS), calibration, ground_truth
        )
    plan = _POLICY_CACHE[source]
    randomize = {} if cell.perturbation is None else {cell.perturbation: cell.magnitude}
    table = ur5e_sim_table(
        cell.task,
        plan.heads[cell.task],
        seeds,
        camera=plan.cameras[cell.task],
        compare=False,
        randomize=randomize,
    )
    episodes = [
        {k: r[k] for k in ("seed", "success", "ended_by", "stops", "steps")}
        for r in table["episodes"]
    ]
    return {**asdict(cell), "success": table["summary"]["ur5e_sim_success"], "episodes": episodes}


# -- the grid --------------------------------------------------------------------------------
def _identity(policy_name: str, sha: str | None, seeds: list[int], calibration: str) -> dict:
    return {"policy": policy_name, "policy_sha256": sha, "seeds": seeds, "calibration": calibration}


def _same_grid(saved: dict, identity: dict) -> bool:
    """Cells of this grid: the same seeds and calibration, and the same policy, known by its
    weights' sha256 where it has one (the same file in a checkout at another path), else by its
    name (the scripted experts)."""
    if any(saved.get(key) != identity[key] for key in ("seeds", "calibration")):
        return False
    if identity["policy_sha256"] is not None:
        return saved.get("policy_sha256") == identity["policy_sha256"]
    return saved.get("policy") == identity["policy"]


def _load_done(path: Path, identity: dict) -> dict[tuple, dict]:
    """The cells an earlier run of the same grid finished; refused if they are another's."""
    done: dict[tuple, dict] = {}
    if not path.is_file():
        return done
    lines = path.read_text().splitlines()
    for number, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):
                continue  # a last line cut off by a kill: that cell runs again
            raise ConfigError(
                f"{path}:{number} is not JSON; move the file away to start over"
            ) from None
        if not _same_grid(row.get("identity") or {}, identity):
            raise ConfigError(
                f"{path} holds cells of another grid ({row.get('identity')}); give another --out"
            )
        cell = Cell(row["perturbation"], row["magnitude"], row["task"])
        done[cell.key] = row
    return done


def run_grid(
    source: str,
    policy_info: dict,
    cells: list[Cell],
    seeds: list[int],
    out: Path,
    *,
    workers: int = 1,
    calibration: Path | None = None,
    ground_truth: bool = False,
    on_cell: Callable[[dict, int, int], None] | None = None,
    run: bool = True,
) -> list[dict]:
    """Every cell not yet in `out/cells.jsonl`, in `workers` processes (0: this one); the
    planned cells' records, in plan order. Without `run`: only those already finished."""
    output_dir(out, create=True)
    identity = _identity(
        policy_info.get("policy", source),
        policy_info.get("policy_sha256"),
        seeds,
        "ground truth" if ground_truth else str(calibration or "rig"),
    )
    log = out / "cells.jsonl"
    done = _load_done(log, identity)
    todo = [c for c in cells if c.key not in done]
    commit = provenance()["git_commit"]  # each cell says which code ran it

    def finished(row: dict) -> None:
        row = {**row, "identity": identity, "commit": commit}
        with log.open("a") as f:
            f.write(json.dumps(row) + "\n")
        done[Cell(row["perturbation"], row["magnitude"], row["task"]).key] = row
        if on_cell is not None:
            on_cell(row, len(done), len(cells))

    if not run:
        todo = []
    if workers == 0:
        for cell in todo:
            finished(run_cell(source, cell, seeds, calibration, ground_truth))
    else:
        _run_parallel(source, todo, seeds, calibration, ground_truth, workers, finished)
    return [done[c.key] for c in cells if c.key in done]


def _run_parallel(source, todo, seeds, calibration, ground_truth, workers, finished) -> None:
    pool = ProcessPoolExecutor(workers, initializer=_init_worker)
    pending: set[Future] = set()
    try:
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < workers:
                pending.add(
                    pool.submit(run_cell, source, queue.pop(0), seeds, calibration, ground_truth)
                )
            ready, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in ready:
                finished(future.result())
    except BaseException:
        # Ctrl-C or a failed cell: the workers' cells in flight are dropped (they would run to
        # their end, up to a minute, before the interpreter could exit); finished ones are kept.
        # The executor has no public way to stop a running task, so its processes are ended.
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()


# -- the report ------------------------------------------------------------------------------
def half_success_magnitude(
    magnitudes: list[float], success: list[float], nominal: float
) -> float | None:
    """The magnitude at which success falls to half the nominal, by linear interpolation
    between the tried magnitudes (nominal at 0); None if it never does."""
    if nominal <= 0:
        return None
    xs, ys, half = [0.0, *magnitudes], [nominal, *success], nominal / 2
    for i in range(1, len(xs)):
        if ys[i] <= half:
            x0, y0, x1, y1 = xs[i - 1], ys[i - 1], xs[i], ys[i]
            return x1 if y0 == y1 else x0 + (y0 - half) * (x1 - x0) / (y0 - y1)
    return None


def summarise(rows: list[dict], tasks: tuple[str, ...]) -> dict:
    """Per perturbation: magnitudes, success per task and mean, failure causes, and where the
    mean success halves. Only magnitudes that every task has finished are summarised (an
    interrupted grid's report shows what is complete)."""
    nominal = {r["task"]: r["success"] for r in rows if r["perturbation"] is None}
    if set(nominal) != set(tasks):
        raise ConfigError("the nominal cells are not all finished yet: nothing to compare with")
    out: dict = {
        "nominal": nominal,
        "nominal_mean": float(np.mean([nominal[t] for t in tasks])),
        "perturbations": {},
    }
    for name in dict.fromkeys(r["perturbation"] for r in rows if r["perturbation"]):
        mine = [r for r in rows if r["perturbation"] == name]
        by = {(r["magnitude"], r["task"]): r for r in mine}
        magnitudes = sorted(m for m in {r["magnitude"] for r in mine}
                            if all((m, t) in by for t in tasks))  # fmt: skip
        if not magnitudes:
            continue
        per_task = {t: [by[(m, t)]["success"] for m in magnitudes] for t in tasks}
        mean = [float(np.mean([per_task[t][i] for t in tasks])) for i in range(len(magnitudes))]
        causes = [
            dict(
                Counter(
                    e["ended_by"] for t in tasks for e in by[(m, t)]["episodes"] if not e["success"]
                )
            )
            for m in magnitudes
        ]
        out["perturbations"][name] = {
            "unit": PERTURBATIONS[name].unit,
            "magnitudes": magnitudes,
            "success": per_task,
            "mean": mean,
            "failures": causes,
            "half_at": half_success_magnitude(magnitudes, mean, out["nominal_mean"]),
            "half_at_per_task": {
                t: half_success_magnitude(magnitudes, per_task[t], nominal[t]) for t in tasks
            },
        }
    return out


def halves_text(at: float | None, largest: float) -> str:
    """Where success halves, or that it did not within the grid."""
    return f"> {largest:g}" if at is None else f"{at:.3g}"


def markdown(summary: dict, tasks: tuple[str, ...], header: str) -> str:
    lines = [
        header,
        "",
        "Nominal (no perturbation): "
        + ", ".join(f"{t} {summary['nominal'][t]:.2f}" for t in tasks)
        + f"; mean {summary['nominal_mean']:.2f}.",
        "",
        "## Where mean success halves",
        "",
        "| perturbation | unit | mean success halves at | per task |",
        "|---|---|---|---|",
    ]
    for name, p in summary["perturbations"].items():
        largest = p["magnitudes"][-1]
        per = ", ".join(f"{t} {halves_text(v, largest)}" for t, v in p["half_at_per_task"].items())
        lines.append(f"| {name} | {p['unit']} | **{halves_text(p['half_at'], largest)}** | {per} |")
    lines += [
        "",
        "## Success per magnitude",
        "",
        "| perturbation | magnitude | " + " | ".join(tasks) + " | mean | failures |",
        "|---|---|" + "---|" * len(tasks) + "---|---|",
    ]
    for name, p in summary["perturbations"].items():
        for i, m in enumerate(p["magnitudes"]):
            cells = " | ".join(f"{p['success'][t][i]:.2f}" for t in tasks)
            failures = ", ".join(f"{k} {v}" for k, v in sorted(p["failures"][i].items())) or "-"
            lines.append(
                f"| {name} | {m:g} {p['unit']} | {cells} | {p['mean'][i]:.2f} | {failures} |"
            )
    return "\n".join(lines) + "\n"


def plot(summary: dict, tasks: tuple[str, ...], out: Path, title: str) -> list[Path]:
    from ecd_robot.experiments.figures import pyplot

    plt = pyplot()
    paths = []
    for name, p in summary["perturbations"].items():
        fig, ax = plt.subplots(figsize=(5.0, 3.2))
        xs = [0.0, *p["magnitudes"]]
        for t in tasks:
            ax.plot(xs, [summary["nominal"][t], *p["success"][t]], marker="o", lw=1, label=t)
        ax.plot(xs, [summary["nominal_mean"], *p["mean"]], color="k", lw=2.5, label="mean")
        ax.set_xlabel(f"{name} ({p['unit']})")
        ax.set_ylabel("success")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title(title, fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"robustness-{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def write_report(
    rows: list[dict], tasks: tuple[str, ...], out: Path, header: str, meta: dict
) -> dict:
    summary = summarise(rows, tasks)
    # The commits the cells ran at (cells from before this field existed say nothing).
    meta = {**meta, "cell_commits": sorted({r["commit"] for r in rows if "commit" in r})}
    write_text_safely(
        out / "robustness.json",
        json.dumps({**meta, "summary": summary, "cells": rows}, indent=1) + "\n",
    )
    write_text_safely(out / "robustness.md", markdown(summary, tasks, header))
    plot(summary, tasks, out, meta.get("policy", ""))
    return summary
