"""Starting a run from a trained policy (`--init-policy`): the trunk, and for every task of the
new sequence the head of the same task, or of its twin on the other robot (`ur5e:push-v3` takes
`push-v3`'s head, and back), so a Meta-World policy adapts to the UR5e model with what it has
learned. Everything that would make the copied weights mean something else is refused before
training starts: another observation layout, another network, or a task it has no head for.
"""

from __future__ import annotations

import dataclasses

import torch

from ecd_robot.envs.task_names import metaworld_twin
from ecd_robot.errors import ConfigError
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

# What may differ between the policy's network and the run's: the head count (mapped by task),
# the initialisation (overwritten) and PackNet's owners (the run's own bookkeeping).
_FREE_FIELDS = ("num_tasks", "init", "weight_owners")


def source_heads(policy_tasks: tuple[str, ...], tasks: tuple[str, ...]) -> list[int]:
    """For each task of the run, the policy's head it starts from: the same task's, else its
    twin's on the other robot; refused, listing the policy's tasks, where there is neither."""
    heads, missing = [], []
    for task in tasks:
        same = [j for j, t in enumerate(policy_tasks) if t == task]
        twin = [j for j, t in enumerate(policy_tasks) if metaworld_twin(t) == metaworld_twin(task)]
        found = same or twin
        if found:
            heads.append(found[0])
        else:
            missing.append(task)
    if missing:
        raise ConfigError(
            f"--init-policy has no head for {', '.join(missing)} (nor for the same task on the "
            f"other robot); its tasks: {', '.join(policy_tasks)}"
        )
    return heads


def _network_differences(source: NetworkSpec, target: NetworkSpec) -> list[str]:
    """Each way the policy's network differs from the run's, with the flag that builds the
    policy's (its input normalisation comes with its learner)."""
    free = {name: getattr(target, name) for name in _FREE_FIELDS}
    source = dataclasses.replace(source, **free)
    out = []
    for f in dataclasses.fields(NetworkSpec):
        theirs, ours = getattr(source, f.name), getattr(target, f.name)
        if theirs == ours:
            continue
        if f.name in ("obs_shift", "obs_scale"):
            out.append("its input normalisation (bc and dagger normalise the input, sac does "
                       "not: use the policy's learner)")  # fmt: skip
        else:
            out.append(f"{f.name} {theirs} (this run: {ours}; give --{f.name.replace('_', '-')} "
                       f"{theirs})")  # fmt: skip
    return list(dict.fromkeys(out))


def initial_actor_state(
    policy_actor: MultiHeadActor,
    policy_tasks: tuple[str, ...],
    policy_layout: str,
    tasks: tuple[str, ...],
    obs_layout: str,
    spec: NetworkSpec,
) -> dict[str, torch.Tensor]:
    """The actor weights a run over `tasks` starts from, taken from a trained policy."""
    if policy_actor.spec.weight_owners:
        raise ConfigError(
            "--init-policy is a PackNet policy: each of its heads sees only part of its trunk, "
            "so its weights cannot start another run"
        )
    if policy_layout != obs_layout:
        raise ConfigError(
            f"--init-policy observes the {policy_layout} layout; this run uses {obs_layout}"
        )
    differences = _network_differences(policy_actor.spec, spec)
    if differences:
        raise ConfigError("--init-policy was built with another network: " + "; ".join(differences))
    heads = source_heads(policy_tasks, tasks)
    source = policy_actor.state_dict()
    target = MultiHeadActor(spec).state_dict()
    a = spec.action_dim
    for name, value in target.items():
        if name.startswith(("mu.", "log_std.")):
            rows = [source[name][j * a : (j + 1) * a] for j in heads]
            target[name] = torch.cat(rows).clone()
        elif name in source and source[name].shape == value.shape and name.startswith("trunk."):
            target[name] = source[name].clone()
    return target
