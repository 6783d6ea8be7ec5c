"""Released policies: a finished run's policy, measured afresh, with its model card.

`policies/NAME/` holds:

- `policy.pt`      the run's final policy checkpoint (the usual contract);
- `card.json`      what the card says, machine-readable: tasks, observation layout, action
                   scale and the checkpoint's SHA-256 (a test holds them to the checkpoint), the
                   command, commit, seed and demonstrations that trained it, its Meta-World
                   success on evaluation seeds training never used, and its Table IV row;
- `README.md`      the card for people, written from `card.json`;
- `config.json`, `metrics.jsonl`, `summary.json`   the run's records, so `ecd view
                   policies/NAME` shows its training curves and `ecd report` reads it.

Checkpoints, buffers and memories stay behind: a release stays under `MAX_RELEASE_BYTES`.
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ecd_robot.continual.run_dir import RunDir
from ecd_robot.errors import ConfigError, RunDirectoryError
from ecd_robot.outputs import output_dir
from ecd_robot.policy import POLICY_FILE, load_policy

MAX_RELEASE_BYTES = 5 * 1024 * 1024
RUN_RECORDS = ("config.json", "metrics.jsonl", "summary.json")
NAME = re.compile(r"^[a-z0-9][a-z0-9._-]*$")


def _code_commit() -> str:
    """The commit the measurements ran at (marked when the tree had uncommitted changes)."""
    from ecd_robot.config import provenance

    info = provenance()
    return info["git_commit"] + (" (with uncommitted changes)" if info["git_dirty"] else "")


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def check_release_target(run: Path, name: str, out_root: Path) -> Path:
    """Everything that can be refused before any evaluation runs; returns the release folder."""
    if not NAME.match(name):
        raise ConfigError(f"release name {name!r}: use lower-case letters, digits, '.', '-', '_'")
    record = RunDir.open(run)
    if not record.read_summary().get("finished"):
        raise RunDirectoryError(f"{run} has not finished training; release a finished run")
    target = out_root / name
    if target.exists():
        raise RunDirectoryError(f"{target} exists; releases are never overwritten")
    load_policy(record.policy_path)  # a corrupt checkpoint fails here, naming itself
    output_dir(out_root)  # a file, a path under a file or an unwritable one: refused now
    return target


def metaworld_rows(run: Path, episodes: int, seed: int, workers: int) -> list[dict[str, Any]]:
    """Every head on its task: `episodes` stochastic + 1 deterministic, evaluation seed `seed`."""
    from ecd_robot.continual.evaluation import Evaluator

    policy = load_policy(run / POLICY_FILE)
    evaluator = Evaluator(policy.tasks, policy.meta.obs_layout, episodes, 1, workers)
    try:
        results = evaluator.evaluate(policy.actor, seed, meta=policy.meta)
    finally:
        evaluator.close()
    return [
        {"task": r.task_name, "success": r.success, "success_deterministic":
         r.success_deterministic, "return": round(r.episode_return, 1)}
        for r in results
    ]  # fmt: skip


def ur5e_rows(
    run: Path, episodes: int, seed: int, on_episode: Callable[[dict], None] | None = None
) -> list[dict[str, Any]]:
    """Table IV: the policy on the simulated UR5e through the full pipeline (rendered camera,
    ArUco, calibration, IK, ruckig, safety, simulated driver) and in Meta-World on the same
    seeds, for each of its tasks that has a UR5e scene; every failure's cause with it."""
    from ecd_robot.deploy.policies import open_policy
    from ecd_robot.deploy.table_iv import plan_for_policy, run_table_iv, scene_tasks

    policy = open_policy(str(run / POLICY_FILE))
    if not scene_tasks(policy):  # nothing of it runs on the UR5e: no Table IV rows
        return []
    plan = plan_for_policy(policy)  # each scene task, its head and calibration checked first
    table = run_table_iv(plan, list(range(seed, seed + episodes)), on_episode=on_episode)
    rows = []
    for record in table["tasks"]:
        failures = [
            {"seed": e["seed"], "ended_by": e["ended_by"], "steps": e["steps"], "stops": e["stops"],
             "final_distance_m": e["final_distance_m"]}
            for e in record["episodes"] if not e["success"]
        ]  # fmt: skip
        rows.append({**record["summary"], "failures": failures})
    return rows


def release(
    run: Path,
    name: str,
    out_root: Path,
    *,
    episodes: int = 10,
    seed: int = 1000,
    workers: int = 2,
    ur5e: bool = True,
    command: str = "",
    on_episode: Callable[[dict], None] | None = None,
) -> Path:
    """Measure a finished run's policy and write it, with its card, to `out_root/name`."""
    target = check_release_target(run, name, out_root)
    record = RunDir.open(run).read_record()
    config = record["config"]
    policy = load_policy(run / POLICY_FILE)
    card: dict[str, Any] = {
        "name": name,
        "tasks": list(policy.tasks),
        "obs_layout": policy.meta.obs_layout,
        "action_scale_m": policy.meta.action_scale_m,
        "policy_sha256": sha256(run / POLICY_FILE),
        "trained_by": {
            "run": str(run),
            "commit": record.get("git_commit", "unknown"),
            "git_dirty": record.get("git_dirty"),
            "seed": config["seed"],
            "method": config["method"],
            "learner": config.get("learner", "sac"),
            "steps_per_task": config["steps_per_task"],
            "demonstrations": config.get("demo", {}),
            "summary": _summary_figures(run),
        },
        "released_by": command,
        "measured_at": _code_commit(),
        "evaluation": {"episodes": episodes, "deterministic_episodes": 1, "seed": seed},
        "metaworld": metaworld_rows(run, episodes, seed, workers),
        "ur5e_sim": ur5e_rows(run, episodes, seed, on_episode) if ur5e else None,
    }
    staging = out_root / f".{name}.partial"
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    shutil.copy2(run / POLICY_FILE, staging / POLICY_FILE)
    for record_file in RUN_RECORDS:
        shutil.copy2(run / record_file, staging / record_file)
    (staging / "card.json").write_text(json.dumps(card, indent=2) + "\n")
    (staging / "README.md").write_text(model_card(card))
    size = sum(p.stat().st_size for p in staging.iterdir())
    if size > MAX_RELEASE_BYTES:
        shutil.rmtree(staging)
        raise RunDirectoryError(f"the release would take {size / 2**20:.1f} MB (at most 5 MB)")
    staging.rename(target)
    return target


def _summary_figures(run: Path) -> dict[str, Any]:
    summary = RunDir(run).read_summary()
    keep = ("average_performance", "forgetting", "mean_buffer_size_per_task", "evaluations")
    return {k: summary[k] for k in keep if k in summary}


def model_card(card: dict[str, Any]) -> str:
    """The card as Markdown, every figure from `card.json`."""
    t = card["trained_by"]
    ev = card["evaluation"]
    lines = [
        f"# {card['name']}",
        "",
        f"A `{t['method']}` continual policy with one head per task, learned by the "
        f"`{t['learner']}` learner: {', '.join(card['tasks'])}.",
        "",
        "```bash",
        f"ecd eval policies/{card['name']} --episodes 10",
        f"ecd deploy --sim --task {card['tasks'][0]} --policy {card['name']}",
        "```",
        "",
        "## How it was trained",
        "",
        f"- run `{t['run']}`, seed {t['seed']}, commit `{t['commit']}`"
        + (" (with uncommitted changes)" if t.get("git_dirty") else ""),
        f"- {t['steps_per_task']:,} steps per task; demonstrations: "
        f"`{json.dumps(t['demonstrations'], sort_keys=True)}`",
        f"- at the end of training (the run's own evaluations): average success "
        f"{t['summary'].get('average_performance', float('nan')):.2f}, forgetting "
        f"{t['summary'].get('forgetting', float('nan')):.2f}, "
        f"{t['summary'].get('mean_buffer_size_per_task', 0):.0f} transitions kept per task",
        f"- released with: `{card['released_by']}`, measured at commit "
        f"`{card.get('measured_at', 'unknown')}`",
        "",
        f"Checkpoint: `policy.pt`, SHA-256 `{card['policy_sha256']}`; observation layout "
        f"`{card['obs_layout']}`, {card['action_scale_m'] * 100:g} cm per step at full action.",
        "",
        "## Meta-World",
        "",
        f"{ev['episodes']} stochastic + {ev['deterministic_episodes']} deterministic episodes per "
        f"task on evaluation seed {ev['seed']}, which training never used.",
        "",
        "| task | success | deterministic | return |",
        "|---|---|---|---|",
    ]
    for row in card["metaworld"]:
        lines.append(
            f"| {row['task']} | {row['success']:.2f} | {row['success_deterministic']:.2f} | "
            f"{row['return']:.0f} |"
        )
    mean = sum(r["success"] for r in card["metaworld"]) / len(card["metaworld"])
    lines += [f"| **mean** | **{mean:.2f}** | | |", "", "## Table IV: the simulated UR5e", ""]
    if card["ur5e_sim"] is None:
        lines.append("Not measured for this release (`--no-ur5e`).")
    elif not card["ur5e_sim"]:
        lines.append("None of its tasks has a UR5e scene (push, push-wall, shelf-place, hammer).")
    else:
        lines += [
            "The full pipeline (rendered camera, ArUco, calibration, IK, ruckig, safety, "
            "simulated driver), deterministic policy, one episode per seed "
            f"{ev['seed']}..{ev['seed'] + ev['episodes'] - 1}, next to Meta-World on the same "
            "seeds.",
            "",
            "| task | UR5e (sim) | Meta-World | failures on the UR5e |",
            "|---|---|---|---|",
        ]
        for row in card["ur5e_sim"]:
            causes = "; ".join(
                f"seed {f['seed']}: {f['ended_by']}" + (f" ({', '.join(f['stops'])})"
                if f["stops"] else "") for f in row["failures"]
            ) or "none"  # fmt: skip
            lines.append(
                f"| {row['task']} | {row['ur5e_sim_success']:.2f} | "
                f"{row.get('metaworld_success', float('nan')):.2f} | {causes} |"
            )
    return "\n".join(lines) + "\n"
