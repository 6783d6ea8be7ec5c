"""`packnet`: iterative pruning (Mallya & Lazebnik, CVPR 2018), with Continual World's settings.

Every kernel weight of the shared trunks has an owner task, held in the networks themselves
(`NetworkSpec.weight_owners`: uint8 buffers in the state dict, so a released policy carries
them and `Policy`, evaluation and deployment apply them without knowing about PackNet):

- at a task's start it claims every free weight (pruned ones, zero);
- while it trains, gradients are masked to the weights it owns, and after every optimiser step
  the weights it does not own are put back exactly (Adam's moments would otherwise move a
  weight whose gradient is masked to zero); biases and LayerNorm train in task 0 only, and each
  task's head trains only in its own task;
- at its end it keeps the largest `1/(tasks left + 1)` of its weights by magnitude, releases the
  rest (owner free, value 0) and retrains the kept ones for `packnet_retrain_fraction` of a
  task's steps on its own data (Continual World: 1e5 of 1e6), then they are frozen for good;
- task k's rows see only the weights with owner <= k (`networks.run_trunk`), so training task
  k+1 leaves every output of tasks <= k bit-identical.

Under the sac learner the critics are pruned the same way (Continual World prunes every shared
variable); the cloning learners train the actor alone. A task's last evaluation is taken before
its pruning, so the accuracy pruning costs shows up as forgetting at the next evaluation. It
keeps no transitions (per-task buffer size 0); what it keeps is one owner byte per kernel weight
for the whole run (`memory_stats`: the weights each task owns, `owned_weights`).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ecd_robot.config import CLONING_LEARNERS, TrainConfig
from ecd_robot.continual.methods import ContinualMethod, TaskContext
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError
from ecd_robot.rl.bc import BehaviourCloning
from ecd_robot.rl.networks import FREE_OWNER, MAX_OWNED_TASKS
from ecd_robot.rl.sac import SAC


def _sac_of(learner) -> SAC:
    """The SAC object behind a learner (SAC itself, or behaviour cloning's)."""
    return getattr(learner, "sac", learner)


class PackNet(ContinualMethod):
    """`packnet`: per-task weight ownership, pruning and freezing (module docstring)."""

    name = "packnet"
    weight_owners = True
    learns_first_task_as_finetune = False  # its networks carry owner masks from the start

    @classmethod
    def check_config(cls, config: TrainConfig) -> None:
        super().check_config(config)
        tasks = len(resolve_sequence(config.sequence))
        if tasks > MAX_OWNED_TASKS:
            raise ConfigError(
                f"method packnet marks each weight with its owner task in one byte: at most "
                f"{MAX_OWNED_TASKS} tasks, got {tasks}"
            )
        from ecd_robot.envs import observation_dim

        smallest = observation_dim(config.obs_layout) * config.sac.hidden_size
        if tasks > smallest:
            raise ConfigError(
                f"method packnet gives each of {tasks} tasks 1/{tasks} of every kernel; the "
                f"first layer has {smallest} weights: raise sac.hidden_size or shorten the sequence"
            )
        if config.learner == "sac" and config.sac.reset_critic_on_task_change:
            raise ConfigError(
                "method packnet partitions the critics' weights among the tasks; a critic "
                "reset at each task would hand every weight back to task 0 and freeze the "
                "critic: drop --reset-critic-on-task-change"
            )
        if config.learner == "sac" and config.sac.update_backend != "autograd":
            raise ConfigError(
                "method packnet masks the trunks' weights per task, which the manual/compiled "
                "SAC gradients do not see; use --update-backend autograd"
            )

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        # (parameter, trainable mask, its frozen values) for the task being trained; rebuilt
        # lazily before the first step of a task, after a resume, and after pruning.
        self._constraints: list[tuple[nn.Parameter, torch.Tensor, torch.Tensor]] = []
        self._constraint_task: int | None = None
        self._owned: dict[int, int] = {}

    def networks(self, sac: SAC) -> list[nn.Module]:
        """The networks PackNet partitions: the actor, and the critics under the sac learner."""
        if self.config.learner in CLONING_LEARNERS:
            return [sac.actor]
        return [sac.actor, sac.critic1, sac.critic2]

    def _owner_buffers(self, sac: SAC) -> list[tuple[nn.Module, nn.Linear, torch.Tensor]]:
        """(network, kernel layer, its owner buffer) for every kernel, target critics included
        (they mirror their critic's owners)."""
        nets = self.networks(sac)
        if len(nets) > 1:
            nets = [*nets, sac.target1, sac.target2]
        out = []
        for net in nets:
            for i, layer in enumerate(net.trunk):
                if isinstance(layer, nn.Linear):
                    out.append((net, layer, getattr(net, f"owner_{i}")))
        return out

    # ----------------------------------------------------------------- the task's constraints
    def _trainable(self, sac: SAC, task: int) -> list[tuple[nn.Parameter, torch.Tensor]]:
        """Every parameter of the partitioned networks with what task `task` may change."""
        shared_free = task == 0  # biases and norms: task 0 only
        out: list[tuple[nn.Parameter, torch.Tensor]] = []
        for net in self.networks(sac):
            for i, layer in enumerate(net.trunk):
                if isinstance(layer, nn.Linear):
                    out.append((layer.weight, getattr(net, f"owner_{i}") == task))
                    out.append((layer.bias, torch.full_like(layer.bias, shared_free, dtype=bool)))
                elif isinstance(layer, nn.LayerNorm):
                    for p in (layer.weight, layer.bias):
                        out.append((p, torch.full_like(p, shared_free, dtype=bool)))
            heads = [net.mu, net.log_std] if net is sac.actor else [net.head]
            width = sac.spec.action_dim if net is sac.actor else 1
            for head in heads:
                for p in (head.weight, head.bias):
                    mask = torch.zeros_like(p, dtype=bool)
                    mask[task * width : (task + 1) * width] = True
                    out.append((p, mask))
        return out

    def _ensure_constraints(self, sac: SAC) -> None:
        task = len(self._finished)
        if self._constraint_task == task:
            return
        self._constraints = [
            (p, mask, p.detach().clone()) for p, mask in self._trainable(sac, task)
        ]
        self._constraint_task = task

    def adjust_gradients(self, learner, batch) -> None:
        self._ensure_constraints(_sac_of(learner))
        for p, mask, _ in self._constraints:
            if p.grad is not None:
                p.grad.mul_(mask)

    def after_step(self, learner) -> None:
        with torch.no_grad():
            for p, mask, frozen in self._constraints:
                p.copy_(torch.where(mask, p, frozen))

    # ----------------------------------------------------------------- claiming and pruning
    def on_task_start(self, ctx: TaskContext) -> None:
        super().on_task_start(ctx)
        if ctx.index == 0:
            return
        with torch.no_grad():
            for _, _, owner in self._owner_buffers(ctx.sac):
                owner[owner == FREE_OWNER] = ctx.index
        self._constraint_task = None

    def _prune(self, sac: SAC, task: int, keep_fraction: float) -> None:
        """Keep the largest `keep_fraction` of the weights `task` owns in each kernel; release
        the rest (owner free, value 0), in the critics' targets too."""
        with torch.no_grad():
            for net in self.networks(sac):
                for i, layer in enumerate(net.trunk):
                    if not isinstance(layer, nn.Linear):
                        continue
                    owner = getattr(net, f"owner_{i}")
                    owned = owner == task
                    n = int(owned.sum())
                    keep = max(1, round(n * keep_fraction)) if n else 0
                    magnitude = torch.where(owned, layer.weight.abs(), -1.0)
                    kept = torch.zeros_like(owned)
                    kept.view(-1)[torch.topk(magnitude.view(-1), keep).indices] = True
                    released = owned & ~kept
                    owner[released] = FREE_OWNER
                    layer.weight[released] = 0.0
                    for target, critic in ((sac.target1, sac.critic1), (sac.target2, sac.critic2)):
                        if net is critic:
                            getattr(target, f"owner_{i}").copy_(owner)
                            target.trunk[i].weight[released] = 0.0
        self._constraint_task = None

    def _retrain(self, ctx: TaskContext, steps: int) -> None:
        """`steps` updates of the kept weights on the task's own data."""
        cloning = self.config.learner in CLONING_LEARNERS
        bc = BehaviourCloning(ctx.sac) if cloning else None
        for step in range(steps):
            batch = self.sample_batch(ctx)
            if bc is not None:
                bc.update(batch, self, step / steps if self.config.demo.bc_cosine_lr else None)
            else:
                ctx.sac.update(batch, self)

    def on_task_end(self, ctx: TaskContext) -> None:
        left = self.num_tasks - ctx.index - 1
        if left > 0:  # the last task keeps every weight still free: nothing to prune
            self._prune(ctx.sac, ctx.index, 1.0 / (left + 1))
            steps = round(self.config.reg.packnet_retrain_fraction * self.config.steps_per_task)
            self._retrain(ctx, steps)
        self._owned[ctx.index] = sum(
            int((getattr(net, name) == ctx.index).sum())
            for net in self.networks(ctx.sac)
            for name in net.owner_names
        )
        super().on_task_end(ctx)

    # ----------------------------------------------------------------- what it keeps
    def buffer_size_per_task(self) -> dict[int, int]:
        return dict.fromkeys(self._finished, 0)  # no transitions: owner bytes

    def memory_stats(self) -> dict[int, dict[str, float]]:
        return {i: {"owned_weights": float(self._owned.get(i, 0))} for i in self._finished}

    def state_arrays(self) -> dict[str, np.ndarray]:
        owned = np.array([self._owned.get(i, -1) for i in self._finished], dtype=np.int64)
        return {**super().state_arrays(), "owned": owned}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        owned = arrays.get("owned", np.full(len(self._finished), -1))
        self._owned = {i: int(k) for i, k in zip(self._finished, owned, strict=True) if k >= 0}
        self._constraint_task = None
