"""Parameter regularisers: after each task, remember the actor's shared trunk and how much each
of its weights mattered; while later tasks train, pull the trunk back towards it.

- `l2`: penalty `l2_coef * sum w (theta - theta_old)^2` with `w` = 1 per finished task;
- `ewc`: the same with `w` the diagonal Fisher information of the finished task's Gaussian
  policy (Elastic Weight Consolidation, Kirkpatrick et al. 2017), `ewc_coef`.

As Continual World implements them (reference: its `methods/regularization.py`, `ewc.py`):
- only the actor's trunk is regularised: the heads are per task, and the critic is left free
  (Continual World's `regularize_critic` is off by default);
- `theta_old` is the trunk at the end of the latest task, and the weights of every finished
  task are summed;
- the Fisher of a Gaussian N(mu, sigma^2) is `(dmu^2 + 2 dsigma^2) / sigma^2` per action
  dimension, summed over dimensions, averaged over `fisher_batches` batches of
  `fisher_batch_size` states of the finished task (its buffer: its SAC transitions, or its
  demonstrations under behaviour cloning), through the finished task's head, clipped to >= 1e-5.

They keep no transitions: their per-task buffer size is 0. What they keep is two trunk-sized
vectors for the whole run (`memory_stats` reports their size in floats).
"""

from __future__ import annotations

import numpy as np
import torch
from torch.func import functional_call, jacrev, vmap

from ecd_robot.config import TrainConfig
from ecd_robot.continual.methods import ContinualMethod, TaskContext
from ecd_robot.rl.hooks import Learner
from ecd_robot.rl.networks import MultiHeadActor
from ecd_robot.rl.replay import Batch

FISHER_FLOOR = 1e-5  # Continual World clips every Fisher weight to at least this
FISHER_CHUNK = 32  # states per vectorised Jacobian: bounds memory to chunk x 2A x |trunk|


def trunk_parameters(actor: MultiHeadActor) -> dict[str, torch.nn.Parameter]:
    """The actor's shared parameters by name (the heads are excluded: one per task)."""
    return dict(actor.trunk.named_parameters())


def gaussian_fisher_diagonal(
    actor: MultiHeadActor, obs: torch.Tensor, head: int
) -> dict[str, torch.Tensor]:
    """Mean over `obs` of the diagonal Fisher of the policy of `head` with respect to the trunk:
    sum over action dimensions of (dmu/dtheta^2 + 2 dsigma/dtheta^2) / sigma^2, per state."""
    trunk = {name: p.detach() for name, p in trunk_parameters(actor).items()}
    # Every other parameter detached too: an output that required grad would chain every
    # chunk's Jacobian into one autograd graph, kept alive to the end (18 GB on CW's network).
    fixed = {name: p.detach() for name, p in actor.named_parameters()}

    def mu_and_sigma(params: dict[str, torch.Tensor], state: torch.Tensor):
        """(mu and sigma, the outputs differentiated; sigma again, as the Fisher's scale)."""
        full = {**fixed, **{f"trunk.{name}": value for name, value in params.items()}}
        task = torch.full((1,), head, dtype=torch.long)
        mu, log_std = functional_call(actor, full, (state[None], task))
        sigma = log_std[0].exp()
        return torch.cat([mu[0], sigma]), sigma.detach()

    total = {name: torch.zeros_like(p) for name, p in trunk.items()}
    for start in range(0, obs.shape[0], FISHER_CHUNK):
        chunk = obs[start : start + FISHER_CHUNK]
        jacobians, sigma = vmap(jacrev(mu_and_sigma, has_aux=True), in_dims=(None, 0))(trunk, chunk)
        # Per state: (dmu^2 + 2 dsigma^2) / sigma^2, summed over the action dimensions.
        scale = torch.cat([sigma.pow(-2), 2 * sigma.pow(-2)], dim=1)  # (N, 2A)
        for name, jac in jacobians.items():  # (N, 2A, *shape)
            weights = scale.reshape(*scale.shape, *([1] * (jac.dim() - 2)))
            total[name] += (jac.detach().square() * weights).sum(dim=(0, 1))
    return {name: value / obs.shape[0] for name, value in total.items()}


class ParameterRegularizer(ContinualMethod):
    """Base of `l2` and `ewc`: the trunk at the end of the latest task and the summed weights;
    the penalty `coef * sum w (theta - theta_old)^2` joins every actor update after task 0."""

    coef_field: str  # the RegularizationConfig field holding the coefficient

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        self.coef = float(getattr(config.reg, self.coef_field))
        self._old: dict[str, torch.Tensor] = {}
        self._weights: dict[str, torch.Tensor] = {}

    def task_weights(self, ctx: TaskContext) -> dict[str, torch.Tensor]:
        """How much each trunk weight matters to the task just finished."""
        raise NotImplementedError

    def on_task_end(self, ctx: TaskContext) -> None:
        super().on_task_end(ctx)
        added = self.task_weights(ctx)
        for name, p in trunk_parameters(ctx.sac.actor).items():
            self._old[name] = p.detach().clone()
            previous = self._weights.get(name, torch.zeros_like(p))
            self._weights[name] = previous + added[name].detach()

    def actor_loss(self, learner: Learner, batch: Batch) -> torch.Tensor | None:
        if not self._old or self.coef == 0:
            return None
        params = trunk_parameters(learner.actor)
        penalty = sum(
            (self._weights[name] * (p - self._old[name]).square()).sum()
            for name, p in params.items()
        )
        return self.coef * penalty

    def buffer_size_per_task(self) -> dict[int, int]:
        return dict.fromkeys(self._finished, 0)  # no transitions: two trunk-sized vectors

    def memory_stats(self) -> dict[int, dict[str, float]]:
        floats = float(2 * sum(v.numel() for v in self._old.values()))
        return {i: {"regularizer_floats": floats} for i in self._finished}

    def state_arrays(self) -> dict[str, np.ndarray]:
        arrays = super().state_arrays()
        for name in self._old:
            arrays[f"reg_old.{name}"] = self._old[name].cpu().numpy()
            arrays[f"reg_weight.{name}"] = self._weights[name].cpu().numpy()
        return arrays

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        for key, value in arrays.items():
            kind, _, name = key.partition(".")
            if kind == "reg_old":
                self._old[name] = torch.from_numpy(np.array(value))
            elif kind == "reg_weight":
                self._weights[name] = torch.from_numpy(np.array(value))


class L2Regularizer(ParameterRegularizer):
    """`l2`: every trunk weight weighted 1 per finished task (Continual World: coefficient 1e5)."""

    name = "l2"
    coef_field = "l2_coef"

    def task_weights(self, ctx: TaskContext) -> dict[str, torch.Tensor]:
        return {name: torch.ones_like(p) for name, p in trunk_parameters(ctx.sac.actor).items()}


class EWC(ParameterRegularizer):
    """`ewc`: the finished task's diagonal Fisher (Continual World: coefficient 1e4)."""

    name = "ewc"
    coef_field = "ewc_coef"

    def task_weights(self, ctx: TaskContext) -> dict[str, torch.Tensor]:
        reg = self.config.reg
        states = [
            ctx.buffer.sample(ctx.rng, reg.fisher_batch_size, ctx.sac.device).obs
            for _ in range(reg.fisher_batches)
        ]
        fisher = gaussian_fisher_diagonal(ctx.sac.actor, torch.cat(states), ctx.index)
        return {name: value.clamp_min(FISHER_FLOOR) for name, value in fisher.items()}


REGULARIZERS = (L2Regularizer, EWC)
