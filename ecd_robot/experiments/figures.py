"""The report's figures (PNG): Fig. 5 per-task success, average success, Fig. 6 and Fig. 7.

Curves are the mean over a variant's seeds at each evaluation step (runs of one variant share
their evaluation steps; an unfinished run shortens its variant's curve), shaded between the
lowest and highest seed.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ecd_robot.experiments.collect import Variant, main_variants

FIG6_FIELD = "replay.memory_size"
FIG7_FIELD = "replay.frechet_weight"
FIG5_FILE, AVERAGE_FILE = "fig5-per-task-success.png", "average-success.png"
FIELD_FIGURES = (  # (field, file, caption)
    (FIG6_FIELD, "fig6-buffer-size.png", "Fig. 6: per-task buffer size"),
    (FIG7_FIELD, "fig7-frechet-weight.png", "Fig. 7: Fréchet (FID) loss weight"),
)
FIGURE_FILES = (FIG5_FILE, AVERAGE_FILE, *(name for _, name, _ in FIELD_FIGURES))


def pyplot():
    """matplotlib.pyplot on the headless Agg backend (never needs a display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def curves(variant: Variant) -> tuple[np.ndarray, np.ndarray]:
    """(steps, success[seed, evaluation, task]) over the evaluations all seeds reached."""
    n = min(len(r.rows) for r in variant.runs)
    steps = np.array([row["step"] for row in variant.runs[0].rows[:n]])
    success = np.array([[row["success"] for row in r.rows[:n]] for r in variant.runs])
    return steps, success


def _band(ax, steps: np.ndarray, values: np.ndarray, label: str, color) -> None:
    """Mean over seeds (axis 0) with the seeds' range shaded."""
    ax.plot(steps, values.mean(axis=0), color=color, lw=1.4, label=label)
    if values.shape[0] > 1:
        ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=color, alpha=0.15)


def _colors(n: int):
    cmap = pyplot().get_cmap("tab10")
    return [cmap(i % 10) for i in range(n)]


def save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    pyplot().close(fig)
    return path


def plot_per_task(variants: list[Variant], tasks: Sequence[str], path: Path) -> Path:
    """Fig. 5: one panel per task, one curve per variant, the task's window shaded."""
    plt = pyplot()
    steps_per_task = int(variants[0].config["steps_per_task"])
    fig, axes = plt.subplots(len(tasks), 1, figsize=(9, 1.25 * len(tasks) + 1.2), sharex=True)
    axes = np.atleast_1d(axes)
    for variant, color in zip(variants, _colors(len(variants)), strict=True):
        steps, success = curves(variant)
        for i, ax in enumerate(axes):
            _band(ax, steps, success[:, :, i], variant.label, color)
    for i, (ax, name) in enumerate(zip(axes, tasks, strict=True)):
        ax.axvspan(i * steps_per_task, (i + 1) * steps_per_task, color="grey", alpha=0.1)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(name, rotation=0, ha="right", va="center", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("environment steps")
    axes[0].legend(fontsize=7, ncol=min(len(variants), 4), loc="lower left",
                   bbox_to_anchor=(0, 1.02))  # fmt: skip
    fig.suptitle("success of each task during continual learning (stochastic policy)", fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def plot_average(variants: list[Variant], path: Path, title: str) -> Path:
    """Average success over all tasks vs training step, one curve per variant."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for variant, color in zip(variants, _colors(len(variants)), strict=True):
        steps, success = curves(variant)
        _band(ax, steps, success.mean(axis=2), variant.label, color)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("average success")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def plot_field_sweep(families: list[list[Variant]], field: str, path: Path, title: str) -> Path:
    """Fig. 6/7: the first family's average-success curves per value of `field`, and every
    family's (one per method) final value against it, so a method compares with its baselines."""
    plt = pyplot()
    short = field.rsplit(".", 1)[-1]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4), width_ratios=[2, 1])
    first = sorted(families[0], key=lambda v: float(v.config[field]))
    for variant, color in zip(first, _colors(len(first)), strict=True):
        steps, success = curves(variant)
        _band(left, steps, success.mean(axis=2), f"{short}={variant.config[field]}", color)
    left.set_title(f"{first[0].method}", fontsize=9)
    left.set_xlabel("environment steps")
    left.set_ylabel("average success")
    left.set_ylim(-0.02, 1.02)
    left.grid(alpha=0.3)
    left.legend(fontsize=8)
    every_value: list[float] = []
    for family, marker in zip(families, itertools.cycle("osD^v<>")):
        points = field_seeds(family, field)
        values = [value for value, _ in points]
        finals = [float(np.mean(seeds)) for _, seeds in points]
        lows, highs = [min(s) for _, s in points], [max(s) for _, s in points]
        every_value += values
        right.errorbar(values, finals, yerr=[np.subtract(finals, lows), np.subtract(highs, finals)],
                       marker=marker, capsize=3, label=family[0].method)  # fmt: skip
    if min(every_value) > 0 and max(every_value) / min(every_value) >= 10:
        right.set_xscale("log")
    right.set_xlabel(short)
    right.set_ylabel("final average success (seeds' range)")
    right.set_ylim(-0.02, 1.02)
    right.grid(alpha=0.3)
    right.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save(fig, path)


def field_seeds(family: list[Variant], field: str) -> list[tuple[float, list[float]]]:
    """(value of `field`, each seed's final average success), by value."""
    ordered = sorted(family, key=lambda v: float(v.config[field]))
    return [(float(v.config[field]), [r.average_success for r in v.runs]) for v in ordered]


def field_families(variants: list[Variant], field: str) -> list[list[Variant]]:
    """Per method, its largest set of variants that differ only in `field` (two values at
    least); the largest set first (ties: by method name)."""
    families: list[list[Variant]] = []
    for method in sorted({v.method for v in variants}):
        groups: dict[tuple, list[Variant]] = {}
        for v in (v for v in variants if v.method == method):
            rest = tuple((k, x) for k, x in v.key if k != field)
            groups.setdefault(rest, []).append(v)
        best = max(groups.values(), key=len)
        if len({v.config.get(field) for v in best}) >= 2:
            families.append(best)
    return sorted(families, key=len, reverse=True)


def comparison_variants(variants: list[Variant]) -> list[Variant]:
    """The variants of the comparison figures: each method's at the paper's main setting."""
    methods = dict.fromkeys(v.method for v in variants)
    return [v for m in methods for v in main_variants(variants, m)]


def write_figures(
    variants: list[Variant], tasks: Sequence[str], out: Path
) -> list[tuple[str, Path]]:
    """Every figure the runs support, as (caption, path)."""
    shown = comparison_variants(variants)
    written = []
    if shown:
        written = [
            ("Fig. 5: success of each task during continual learning",
             plot_per_task(shown, tasks, out / FIG5_FILE)),
            ("Average success over all tasks during continual learning",
             plot_average(shown, out / AVERAGE_FILE,
                          "average success (stochastic policy)")),
        ]  # fmt: skip
    for field, name, caption in FIELD_FIGURES:
        families = field_families(variants, field)
        if families:
            title = f"{caption} ({', '.join(f[0].method for f in families)})"
            written.append((title, plot_field_sweep(families, field, out / name, title)))
    return written


def missing_figure_notes(variants: list[Variant]) -> list[str]:
    notes = []
    if not field_families(variants, FIG6_FIELD):
        notes.append(
            "Fig. 6 (buffer size) needs runs of one method that differ only in memory_size, "
            "e.g. `ecd sweep … --grid memory_size=100,500,1000`."
        )
    if not field_families(variants, FIG7_FIELD):
        notes.append(
            "Fig. 7 (Fréchet weight) needs ecd runs that differ only in frechet_weight, "
            "e.g. `ecd sweep … --grid frechet_weight=0.1,1,10,100,1000`."
        )
    return notes
