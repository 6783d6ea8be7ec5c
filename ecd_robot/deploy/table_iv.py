"""Table IV on the simulated UR5e: a policy's success per task through the full deployment
pipeline, next to Meta-World on the same seeds (`ecd eval --robot ur5e-sim`, `ecd demo`,
`ecd release`).

Everything a run could refuse (the policy, task names, heads, calibrations) is checked by
`plan_table_iv` before the first episode, so a late refusal never throws finished episodes away.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ecd_robot.deploy.policies import DeployPolicy, PolicyHead, open_policy
from ecd_robot.deploy.sim import deployment_camera, ur5e_sim_table
from ecd_robot.errors import ConfigError
from ecd_robot.perception.camera import CameraModel
from ecd_robot.world.perturbations import spec_text
from ecd_robot.world.tasks import TASKS


@dataclass(frozen=True)
class TableIVPlan:
    policy: DeployPolicy
    tasks: list[str]
    cameras: dict[str, CameraModel | None]  # per task; None: the simulated camera's truth
    heads: dict[str, PolicyHead]  # per task: the policy as the loop runs it

    @property
    def checkpoint(self) -> Path | None:
        """The checkpoint file; None for the scripted experts."""
        return None if self.policy.checkpoint is None else self.policy.checkpoint.path


def plan_table_iv(
    source: str,
    checkpoint: Path | None = None,
    tasks: list[str] | None = None,
    calibration: Path | None = None,
    ground_truth: bool = False,
) -> TableIVPlan:
    """Open the policy (`scripted`, or anything `load_policy` takes) and plan its Table IV
    (`plan_for_policy`)."""
    return plan_for_policy(open_policy(source, checkpoint), tasks, calibration, ground_truth)


def scene_tasks(policy: DeployPolicy) -> list[str]:
    """The policy's tasks that have a UR5e scene, each once, in its head order."""
    return list(dict.fromkeys(t for t in policy.tasks if t in TASKS))


def plan_for_policy(
    policy: DeployPolicy,
    tasks: list[str] | None = None,
    calibration: Path | None = None,
    ground_truth: bool = False,
) -> TableIVPlan:
    """Check every task (default: `scene_tasks(policy)`), its head and its camera's
    calibration, before any episode."""
    chosen = list(dict.fromkeys(tasks)) if tasks else scene_tasks(policy)
    if not chosen:
        raise ConfigError(
            f"none of the policy's tasks ({', '.join(policy.tasks)}) has a UR5e scene; "
            f"scenes: {', '.join(sorted(TASKS))}"
        )
    cameras, heads = {}, {}
    for task in chosen:
        heads[task] = policy.head(task)  # unknown tasks, heads and layouts refused here
        cameras[task] = deployment_camera(task, calibration, ground_truth)
    return TableIVPlan(policy, chosen, cameras, heads)


def run_table_iv(
    plan: TableIVPlan,
    seeds: list[int],
    *,
    compare: bool = True,
    max_steps: int = 200,
    record_dir: Path | None = None,
    on_task: Callable[[str], None] | None = None,
    on_episode: Callable[[dict], None] | None = None,
    randomize: dict[str, float] | None = None,
) -> dict:
    """Every planned task's episodes, one per seed; the record `ecd eval --robot ur5e-sim`
    writes: the robot, the policy, the seeds and each task's summary and episode rows. With
    `randomize` ({name: magnitude}, `deploy.randomize`) every episode is perturbed; the
    Meta-World column stays nominal."""
    records = []
    for task in plan.tasks:
        if on_task is not None:
            on_task(task)
        table = ur5e_sim_table(
            task, plan.heads[task], seeds, camera=plan.cameras[task], compare=compare,
            max_steps=max_steps, on_episode=on_episode, record_dir=record_dir,
            policy_info=plan.policy.info, randomize=randomize,
        )  # fmt: skip
        records.append(table)
    out = {"robot": "ur5e-sim", "policy": plan.policy.name, "seeds": seeds, "tasks": records}
    if randomize:
        out["randomize"] = spec_text(randomize)
    return out
