"""Reports of the offline distillation benchmarks from their JSON-lines rows.

- `bench/distill_fidelity.py` rows (task, method, size, seed, success, action_mse): behaviour
  cloning on each memory alone; a table per memory rule and size, a success-vs-size figure.
- rows of the retired `bench/continual_bc.py`, now `ecd train --learner bc` (method,
  finished_task, task, success vector): CW10 learned by
  behaviour cloning with each memory replayed. Its rows carry no seed: each file is one seed's
  run of the methods it holds (a method twice in one file is refused).

Cells are means over seeds with the same 90% bootstrap interval as the training report.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ecd_robot.errors import ConfigError
from ecd_robot.experiments.stats import bootstrap_ci

FIDELITY_KEYS = {"task", "method", "size", "seed", "success", "action_mse"}
CONTINUAL_BC_KEYS = {"method", "finished_task", "task", "success"}


def read_rows(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise ConfigError(f"benchmark rows {path} do not exist")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{path} line {n} is not JSON: {exc}") from exc
    if not rows:
        raise ConfigError(f"{path} holds no rows")
    return rows


def rows_kind(path: Path, rows: list[dict[str, Any]]) -> str:
    keys = set(rows[0])
    if keys >= FIDELITY_KEYS:
        return "distill_fidelity"
    if keys >= CONTINUAL_BC_KEYS:
        return "continual_bc"
    raise ConfigError(
        f"{path}: rows of an unknown benchmark (keys {', '.join(sorted(keys))}); ecd report "
        "reads bench/distill_fidelity.py and bench/continual_bc.py rows"
    )


def build_bench_report(paths: Sequence[Path], out: Path) -> list[Path]:
    """Render benchmark row files (all of one benchmark) into `out`."""
    by_file = {Path(p).resolve(): Path(p) for p in reversed(list(paths))}  # a file twice: once
    unique = list(reversed(by_file.values()))
    loaded = [(p, read_rows(p)) for p in unique]
    kinds = {rows_kind(p, rows) for p, rows in loaded}
    if len(kinds) > 1:
        raise ConfigError(
            f"rows of different benchmarks ({', '.join(sorted(kinds))}); report them separately"
        )
    out.mkdir(parents=True, exist_ok=True)
    if kinds == {"distill_fidelity"}:
        return fidelity_report(_deduplicated(loaded), unique, out)
    return continual_bc_report(loaded, out)


def _deduplicated(loaded: list[tuple[Path, list[dict[str, Any]]]]) -> list[dict[str, Any]]:
    """Fidelity rows of all files; a (task, memory, init, size, seed) measured twice is refused."""
    seen: dict[tuple, Path] = {}
    rows = []
    for path, file_rows in loaded:
        for r in file_rows:
            key = (r["task"], r["method"], r.get("init"), r["size"], r["seed"])
            if key in seen:
                raise ConfigError(
                    f"{path} repeats the measurement {key} of {seen[key]}; give each once"
                )
            seen[key] = path
            rows.append(r)
    return rows


# ----------------------------------------------------------------------------- fidelity
def fidelity_report(rows: list[dict[str, Any]], sources: Sequence[Path], out: Path) -> list[Path]:
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    memories: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in rows:
        # `full` trains on all data: its size is the data's, one row per task and seed. Memories
        # built from another initialisation (distillation `init`) are rows of their own.
        size = 0 if r["method"] == "full" else int(r["size"])
        name = r["method"] if r.get("init") in (None, "random") or r["method"] == "full" else (
            f"{r['method']} (init {r['init']})"
        )  # fmt: skip
        memories.setdefault((name, size), []).append(r)
    order = sorted(memories, key=lambda k: (k[1], k[0] != "full", k[0]))
    seeds = sorted({r["seed"] for r in rows})
    md = [
        "# Distillation fidelity: behaviour cloning on each memory alone",
        "",
        f"Sources: {', '.join(f'`{p}`' for p in sources)}; tasks {', '.join(tasks)}; "
        f"seeds {', '.join(map(str, seeds))}. Cells: success, mean over seeds "
        "[90% bootstrap interval]; the mean column averages tasks within each seed first.",
        "",
        "| memory | size | " + " | ".join(tasks) + " | mean success | mean action MSE |",
        "|" + "---|" * (len(tasks) + 4),
    ]
    csv_path = out / "distill-fidelity.csv"
    curve: dict[str, list[tuple[int, float, float, float]]] = {}
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["memory", "size", "task", "success", "success_ci_low",
                         "success_ci_high", "action_mse", "seeds"])  # fmt: skip
        for method, size in order:
            group = memories[(method, size)]
            cells = []
            for task in tasks:
                mine = [r for r in group if r["task"] == task]
                e = bootstrap_ci([r["success"] for r in mine])
                mse = float(np.mean([r["action_mse"] for r in mine])) if mine else float("nan")
                cells.append(e.text())
                writer.writerow([method, size or "all", task, f"{e.mean:.4g}", f"{e.low:.4g}",
                                 f"{e.high:.4g}", f"{mse:.4g}", e.n])  # fmt: skip
            per_seed = [
                np.mean([r["success"] for r in group if r["seed"] == s])
                for s in seeds
                if any(r["seed"] == s for r in group)
            ]
            mean = bootstrap_ci(per_seed)
            mse = float(np.mean([r["action_mse"] for r in group]))
            writer.writerow(
                [method, size or "all", "mean"]
                + [f"{x:.4g}" for x in (mean.mean, mean.low, mean.high, mse)]
                + [mean.n]
            )
            md.append(f"| {method} | {size or 'all'} | " + " | ".join(cells)
                      + f" | {mean.text()} | {mse:.3f} |")  # fmt: skip
            curve.setdefault(method, []).append((size, mean.mean, mean.low, mean.high))
    figure = _plot_fidelity(curve, out / "distill-fidelity.png")
    md += ["", f"CSV: [{csv_path.name}]({csv_path.name})", "", f"![success vs size]({figure.name})"]
    report = out / "report.md"
    report.write_text("\n".join(md) + "\n")
    return [report, csv_path, figure]


def _plot_fidelity(curve: dict[str, list[tuple[int, float, float, float]]], path: Path) -> Path:
    from ecd_robot.experiments.figures import pyplot, save

    fig, ax = pyplot().subplots(figsize=(7, 4))
    for method, points in sorted(curve.items()):
        if method == "full":
            _, mean, low, high = points[0]
            ax.axhline(mean, color="black", ls="--", lw=1, label="full data")
            ax.axhspan(low, high, color="black", alpha=0.08)
            continue
        points = sorted(points)
        sizes = [p[0] for p in points]
        means = np.array([p[1] for p in points])
        ax.errorbar(sizes, means, yerr=[means - [p[2] for p in points],
                                        np.array([p[3] for p in points]) - means],
                    marker="o", capsize=3, label=method)  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlabel("memory size (state-action pairs per task)")
    ax.set_ylabel("success of the cloned policy")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


# ----------------------------------------------------------------------------- continual BC
def continual_bc_report(loaded: list[tuple[Path, list[dict[str, Any]]]], out: Path) -> list[Path]:
    """Average success and forgetting per method; each file one seed of its methods."""
    by_method: dict[str, list[tuple[float, float]]] = {}
    tasks: list[str] = []
    for path, rows in loaded:
        methods = list(dict.fromkeys(r["method"] for r in rows))
        for method in methods:
            mine = sorted((r for r in rows if r["method"] == method),
                          key=lambda r: r["finished_task"])  # fmt: skip
            if len({r["finished_task"] for r in mine}) != len(mine):
                raise ConfigError(f"{path}: method {method} appears twice; one seed per file")
            if len(mine) != len(mine[0]["success"]):
                raise ConfigError(
                    f"{path}: method {method} stopped after {len(mine)} of "
                    f"{len(mine[0]['success'])} tasks; a cut-short run is not a seed"
                )
            after = np.array([r["success"] for r in mine], dtype=float)
            tasks = tasks or [r["task"] for r in mine]
            final = after[-1]
            forgetting = [after[i, i] - final[i] for i in range(len(mine))]
            by_method.setdefault(method, []).append(
                (float(final.mean()), float(np.mean(forgetting)))
            )
    md = [
        "# Continual behaviour cloning: each memory replayed through the KL",
        "",
        f"Sources: {', '.join(f'`{p}`' for p, _ in loaded)} (each file one seed); "
        f"{len(tasks)} tasks. Cells: mean over seeds [90% bootstrap interval]; average success "
        "after the last task, forgetting = success right after a task's training minus at the "
        "end (Continual World's definitions on per-task evaluations).",
        "",
        "| method | average success ↑ | forgetting ↓ | seeds |",
        "|---|---|---|---|",
    ]
    csv_path = out / "continual-bc.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["method", "average_success", "average_success_ci_low",
                         "average_success_ci_high", "forgetting", "forgetting_ci_low",
                         "forgetting_ci_high", "seeds"])  # fmt: skip
        for method, values in by_method.items():
            perf = bootstrap_ci([v[0] for v in values])
            forg = bootstrap_ci([v[1] for v in values])
            md.append(f"| {method} | {perf.text()} | {forg.text()} | {perf.n} |")
            triples = (perf.mean, perf.low, perf.high, forg.mean, forg.low, forg.high)
            writer.writerow([method, *(f"{x:.4g}" for x in triples), perf.n])
    md += ["", f"CSV: [{csv_path.name}]({csv_path.name})"]
    report = out / "report.md"
    report.write_text("\n".join(md) + "\n")
    return [report, csv_path]
