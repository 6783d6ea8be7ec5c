"""`ecd report`: the paper's tables and figures from run directories only.

Tables (Markdown in report.md, each also as CSV): every variant; Table I (the replay-method
comparison), Table II (buffer storage strategies: Random = pd, Ours = ecd, Full) and Table III
(the ablation PD, PD+KRR, PD+KRR+FID) as far as their methods were run. Each cell is the mean
over seeds with its 90% bootstrap interval (Continual World's BootstrapCI). Figures (PNG):
per-task success during training (Fig. 5), average success, buffer sizes (Fig. 6) and Fréchet
weights (Fig. 7) where the runs vary those fields. A scale note heads the report, so a reduced
run can never pass for the paper's.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from ecd_robot.experiments import figures
from ecd_robot.experiments.collect import (
    RunResult,
    Variant,
    check_one_sequence,
    collect_runs,
    group_variants,
    main_variants,
    score,
    smoothing_of,
    split_references,
)
from ecd_robot.experiments.stats import Estimate, bootstrap_ci

PAPER_STEPS_PER_TASK = 1_000_000
PAPER_SEEDS = 3

# The paper's row names, in its order.
TABLE_I = (
    ("finetune", "Finetune"),
    ("perfect_memory", "Perfect Memory"),
    ("icarl", "iCaRL"),
    ("agem", "A-GEM"),
    ("gpm", "GPM"),
    ("ofss", "OFSS"),
    ("mtt", "MTT"),
    ("coreset", "Coreset (k-center)"),
    ("ecd", "Ours (ECD)"),
    ("full", "Full"),
)
TABLE_II = (("pd", "Random"), ("ecd", "Ours"), ("full", "Full"))
TABLE_III = (("pd", "PD"), ("pd_krr", "PD+KRR"), ("ecd", "PD+KRR+FID"))
# Not in the paper: the methods people compare against on Continual World (its anchors), with
# the paper's method beside them.
CONTINUAL_WORLD_TABLE = (
    ("packnet", "PackNet"),
    ("ewc", "EWC"),
    ("l2", "L2"),
    ("clonex", "ClonEx (behaviour-cloning replay)"),
    ("ecd", "Ours (ECD)"),
)
METHOD_ORDER = [m for m, _ in TABLE_I] + ["pd", "pd_krr", "packnet", "ewc", "l2", "clonex"]
PAPER_TABLES = (  # (heading, file stem, rows)
    ("Table I: comparison with replay-based methods", "table-i", TABLE_I),
    ("Table II: buffer storage strategies", "table-ii", TABLE_II),
    ("Table III: ablation of the components", "table-iii", TABLE_III),
    ("Continual World's methods (not in the paper)", "table-cw", CONTINUAL_WORLD_TABLE),
)
# Every file a report writes into its folder; a new render removes those it did not write.
REPORT_FILES = frozenset(
    {"report.md", "references.csv", "comparison.csv", *figures.FIGURE_FILES}
    | {f"{stem}.csv" for _, stem, _ in PAPER_TABLES}
)


@dataclass
class Row:
    name: str
    variant: Variant
    average_success: Estimate
    buffer_size_per_task: float  # the variant's runs' mean over finished tasks
    kept_besides: dict[str, float]  # the runs' mean of what else they keep, by unit
    forgetting: Estimate
    forward_transfer: Estimate


def variant_row(name: str, variant: Variant) -> Row:
    runs = variant.runs
    return Row(
        name=name,
        variant=variant,
        average_success=bootstrap_ci([r.average_success for r in runs]),
        buffer_size_per_task=sum(r.mean_buffer_size_per_task for r in runs) / len(runs),
        kept_besides=_mean_kept(runs),
        forgetting=bootstrap_ci([r.forgetting for r in runs]),
        forward_transfer=bootstrap_ci([r.forward_transfer for r in runs]),
    )


def _mean_kept(runs: list[RunResult]) -> dict[str, float]:
    units = sorted({unit for r in runs for unit in r.kept_besides_transitions})
    return {u: sum(r.kept_besides_transitions.get(u, 0.0) for r in runs) / len(runs) for u in units}


def _kept_text(kept: dict[str, float]) -> str:
    return ", ".join(f"{n:,.0f} {unit}" for unit, n in kept.items()) or "—"


def _order(variant: Variant) -> tuple[int, str]:
    rank = METHOD_ORDER.index(variant.method) if variant.method in METHOD_ORDER else 99
    return rank, variant.label


def paper_table(variants: list[Variant], names: Sequence[tuple[str, str]]) -> list[Row]:
    """The paper's rows in its order; a variant not at the main setting keeps its label."""
    rows = []
    for method, name in names:
        for variant in main_variants(variants, method):
            shown = name if variant.label == method else f"{name} — {variant.label}"
            rows.append(variant_row(shown, variant))
    return rows


def _buffer_text(size: float) -> str:
    return f"{size:,.0f}"


def markdown_table(rows: list[Row], with_ft: bool) -> str:
    head = ["method", "average success ↑", "per-task buffer size ↓", "also kept (run's end)",
            "forgetting ↓"]  # fmt: skip
    if with_ft:
        head.append("forward transfer ↑")
    head.append("seeds")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [
            row.name,
            row.average_success.text(),
            _buffer_text(row.buffer_size_per_task),
            _kept_text(row.kept_besides),
            row.forgetting.text(),
        ]
        if with_ft:
            cells.append(row.forward_transfer.text())
        cells.append(",".join(str(s) for s in row.variant.seeds))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_csv(rows: list[Row], path: Path) -> Path:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            ["method", "variant", "seeds", "average_success", "average_success_ci_low",
             "average_success_ci_high", "buffer_size_per_task", "kept_besides_transitions",
             "forgetting",
             "forgetting_ci_low", "forgetting_ci_high", "forward_transfer",
             "forward_transfer_ci_low", "forward_transfer_ci_high"]
        )  # fmt: skip
        for row in rows:
            writer.writerow(
                [row.name, row.variant.label, " ".join(str(s) for s in row.variant.seeds)]
                + [_num(x) for x in _triple(row.average_success)]
                + [_num(row.buffer_size_per_task), _kept_text(row.kept_besides)]
                + [_num(x) for x in _triple(row.forgetting)]
                + [_num(x) for x in _triple(row.forward_transfer)]
            )
    return path


def _triple(e: Estimate) -> tuple[float, float, float]:
    """Mean and interval; one seed has no interval (blank cells, as in the Markdown)."""
    nan = float("nan")
    return (e.mean, e.low, e.high) if e.n >= 2 else (e.mean, nan, nan)


def _num(x: float) -> str:
    return "" if math.isnan(x) else f"{x:.6g}"


def scale_note(variants: list[Variant], references: list[RunResult]) -> list[str]:
    """One line per variant on its scale, headed by a warning when below the paper's."""
    lines = []
    runs = [r for v in variants for r in v.runs]
    smallest = min(int(r.config["steps_per_task"]) for r in runs)
    seeds = min(len(v.runs) for v in variants)
    if smallest < PAPER_STEPS_PER_TASK or seeds < PAPER_SEEDS:
        lines.append(
            f"**Reduced scale — not comparable with the paper's numbers.** The paper trains "
            f"{PAPER_STEPS_PER_TASK:,} steps per task with {PAPER_SEEDS} seeds; these runs train "
            f"as few as {smallest:,} steps per task with as few as {seeds} seed(s)."
        )
        lines.append("")
    lines.append("| variant | tasks | steps per task | seeds | evaluations | eval episodes "
                 "| Meta-World | commit | state | wall time per run |")  # fmt: skip
    lines.append("|---|---|---|---|---|---|---|---|---|---|")
    for v in sorted(variants, key=_order):
        c = v.config
        commits = sorted({r.commit for r in v.runs})
        unfinished = [r for r in v.runs if not r.finished]
        state = "finished" if not unfinished else (
            f"{len(unfinished)} unfinished (up to step "
            f"{max(r.rows[-1]['step'] for r in unfinished):,})"
        )  # fmt: skip
        lines.append(
            f"| {v.label} | {len(v.runs[0].tasks)} ({c['sequence']}) | "
            f"{int(c['steps_per_task']):,} | {','.join(map(str, v.seeds))} | "
            f"every {int(c['eval_every']):,} steps ({len(v.runs[0].rows)} per run) | "
            f"{c['eval_episodes']} + {c['eval_deterministic_episodes']} deterministic | "
            f"{', '.join(sorted({r.metaworld_version for r in v.runs}))} | "
            f"{', '.join(commits)} | {state} | {_wall_text(v.runs)} |"
        )
    if references:
        steps = sorted({int(r.config["steps_per_task"]) for r in references})
        tasks = sorted({r.tasks[0] for r in references})
        lines.append("")
        lines.append(
            f"Forward transfer against {len(references)} single-task reference run(s) of "
            f"{len(tasks)} task(s), {', '.join(f'{s:,}' for s in steps)} steps each."
        )
    return lines


def _wall_text(runs: list[RunResult]) -> str:
    """Mean training wall time (evaluations included) at each run's last evaluation."""
    times = [r.rows[-1].get("wall_time_s") for r in runs]
    known = [t for t in times if t is not None]
    return f"{sum(known) / len(known) / 60:.0f} min" if known else "—"


@dataclass
class Report:
    out: Path
    files: list[Path]  # report.md first


def build_report(
    paths: Sequence[Path],
    out: Path,
    title: str | None = None,
    include_unfinished: bool = False,
) -> Report:
    """Read the runs, write report.md, the CSV tables and the PNG figures into `out`."""
    collected = collect_runs(paths, include_unfinished)
    continual, references = split_references(collected.runs)
    if not continual:
        return build_reference_report(references, out)
    tasks = check_one_sequence(continual)
    score(continual, references)
    variants = sorted(group_variants(continual), key=_order)
    with_ft = bool(references)
    out.mkdir(parents=True, exist_ok=True)
    files: list[Path] = []
    sequence = continual[0].config["sequence"]
    md = [f"# {title or 'Continual learning report'}: {sequence} ({len(tasks)} tasks)", ""]
    md += scale_note(variants, references)
    if collected.left_out:
        md += ["", f"Left out ({len(collected.left_out)}):"]
        md += [f"- `{why}`" for why in collected.left_out]
    ks = sorted({smoothing_of(r) for r in continual})
    md += [
        "",
        "Cells: mean over seeds [90% bootstrap interval, 4000 resamples; none for one seed]. "
        "Continual World's definitions: average success = mean over tasks of the last K "
        "evaluations of the run; forgetting = the last K evaluations in the task's window minus "
        "the last K of the run; forward transfer = normalised AUC against the references over "
        "the same window; per-task buffer size = transitions the method keeps per finished "
        "task; also kept = what a method keeps instead of transitions, for the whole run at "
        "its end (GPM's basis vectors, EWC's and L2's penalty weights and old parameters, "
        f"PackNet's owner byte per kernel weight). K = {', '.join(map(str, ks))} here "
        "(Continual World: 5 of its 50 evaluations "
        "per task, the last tenth of the window; runs evaluated less often use the same last "
        "tenth, at least one evaluation).",
        "",
    ]
    all_rows = [variant_row(v.label, v) for v in variants]
    sections = [("All runs", "comparison", all_rows)]
    for label, stem, names in PAPER_TABLES:
        rows = paper_table(variants, names)
        # Two of its methods, not two rows: one method's kl_weight sweep compares nothing.
        if len({m for m, _ in names if main_variants(variants, m)}) >= 2:
            sections.append((label, stem, rows))
        else:
            md += [f"*{label}: not enough of its methods were run "
                   f"({', '.join(m for m, _ in names)}).*", ""]  # fmt: skip
    for label, stem, rows in sections:
        md += [f"## {label}", "", markdown_table(rows, with_ft), ""]
        files.append(write_csv(rows, out / f"{stem}.csv"))
        md.append(f"CSV: [{stem}.csv]({stem}.csv)")
        md.append("")
    md += ["## Per-task success at the end (mean over seeds of the last K evaluations)", ""]
    md += per_task_table(variants, tasks)
    md.append("")
    for field, label in ((figures.FIG6_FIELD, "Fig. 6"), (figures.FIG7_FIELD, "Fig. 7")):
        families = figures.field_families(variants, field)
        if families:
            md += [f"## {label}: final average success by {field.rsplit('.', 1)[-1]}", ""]
            md += [*field_sweep_table(families, field), ""]
    md += ["## Figures", ""]
    for caption, path in figures.write_figures(variants, tasks, out):
        files.append(path)
        md += [f"### {caption}", "", f"![{caption}]({path.name})", ""]
    for note in figures.missing_figure_notes(variants):
        md += [f"*{note}*", ""]
    report_path = out / "report.md"
    report_path.write_text("\n".join(md).rstrip() + "\n")
    files.insert(0, report_path)
    remove_stale(out, files)
    return Report(out, files)


def remove_stale(out: Path, written: list[Path]) -> None:
    """Delete the report files of an earlier render that this one did not write (a table that
    no longer has two of its methods, a figure whose runs are gone); nothing else in `out`."""
    for name in REPORT_FILES - {p.name for p in written}:
        (out / name).unlink(missing_ok=True)


def field_sweep_table(families: list[list[Variant]], field: str) -> list[str]:
    """One row per method: the mean over seeds [lowest, highest seed] at each value of `field`."""

    def cell(seeds: list[float]) -> str:
        mean = f"{sum(seeds) / len(seeds):.2f}"
        return mean if len(seeds) == 1 else f"{mean} [{min(seeds):.2f}, {max(seeds):.2f}]"

    columns = sorted({float(v.config[field]) for f in families for v in f})
    lines = ["| method | " + " | ".join(f"{c:g}" for c in columns) + " |",
             "|---|" + "---|" * len(columns)]  # fmt: skip
    for family in families:
        cells = {value: cell(seeds) for value, seeds in figures.field_seeds(family, field)}
        row = " | ".join(cells.get(c, "—") for c in columns)
        lines.append(f"| {family[0].method} | {row} |")
    return lines


def per_task_table(variants: list[Variant], tasks: Sequence[str]) -> list[str]:
    head = "| variant | " + " | ".join(tasks) + " |"
    lines = [head, "|" + "---|" * (len(tasks) + 1)]
    for v in variants:
        cells = []
        for i in range(len(tasks)):
            cells.append(f"{sum(r.per_task_success[i] for r in v.runs) / len(v.runs):.2f}")
        lines.append(f"| {v.label} | " + " | ".join(cells) + " |")
    return lines


def build_reference_report(runs: list[RunResult], out: Path) -> Report:
    """Single-task reference runs only: each task's AUC (what forward transfer divides by)."""
    from ecd_robot.continual.metrics import reference_auc

    out.mkdir(parents=True, exist_ok=True)
    by_task: dict[str, list[RunResult]] = {}
    for run in runs:
        by_task.setdefault(run.tasks[0], []).append(run)
    md = ["# Single-task reference runs", ""]
    steps = sorted({int(r.config["steps_per_task"]) for r in runs})
    if min(steps) < PAPER_STEPS_PER_TASK:
        md += [
            f"**Reduced scale**: {', '.join(f'{s:,}' for s in steps)} steps per run; Continual "
            f"World's references train {PAPER_STEPS_PER_TASK:,}.",
            "",
        ]
    md += [
        "| task | AUC (mean success over training) | final success | seeds |",
        "|---|---|---|---|",
    ]
    csv_path = out / "references.csv"
    with csv_path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["task", "auc", "auc_ci_low", "auc_ci_high", "final_success", "seeds"])
        for task, task_runs in sorted(by_task.items()):
            auc = bootstrap_ci(
                [reference_auc(r.rows, int(r.config["steps_per_task"])) for r in task_runs]
            )
            final = bootstrap_ci([r.rows[-1]["success"][0] for r in task_runs])
            seeds = sorted(r.seed for r in task_runs)
            md.append(f"| {task} | {auc.text()} | {final.text()} | {','.join(map(str, seeds))} |")
            writer.writerow([task, *(_num(x) for x in _triple(auc)), _num(final.mean),
                             " ".join(map(str, seeds))])  # fmt: skip
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    remove_stale(out, [path, csv_path])
    return Report(out, [path, csv_path])
