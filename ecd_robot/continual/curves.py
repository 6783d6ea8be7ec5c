"""Per-task success curves of a run (the paper's Fig. 5 layout), written as PNG."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any


def plot_success_curves(
    rows: Sequence[dict[str, Any]],
    tasks: Sequence[str],
    steps_per_task: int,
    out: Path,
    title: str = "",
) -> Path:
    """One panel per task: stochastic success vs global step, task windows shaded."""
    import matplotlib

    matplotlib.use("Agg")  # headless: never needs a display
    import matplotlib.pyplot as plt

    steps = [row["step"] for row in rows]
    n = len(tasks)
    fig, axes = plt.subplots(n + 1, 1, figsize=(8, 1.4 * (n + 1) + 0.6), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, tasks, strict=False)):
        ax.axvspan(i * steps_per_task, (i + 1) * steps_per_task, color="tab:blue", alpha=0.08)
        ax.plot(steps, [row["success"][i] for row in rows], color="tab:blue", lw=1.5)
        ax.set_ylim(-0.05, 1.05)
        ax.set_ylabel(f"{i}: {name}", rotation=0, ha="right", va="center", fontsize=8)
        ax.grid(alpha=0.3)
    mean = [sum(row["success"]) / n for row in rows]
    axes[-1].plot(steps, mean, color="black", lw=1.5)
    axes[-1].set_ylim(-0.05, 1.05)
    axes[-1].set_ylabel("average", rotation=0, ha="right", va="center", fontsize=8)
    axes[-1].set_xlabel("environment steps")
    axes[-1].grid(alpha=0.3)
    fig.suptitle(title or "success rate (stochastic policy)", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
