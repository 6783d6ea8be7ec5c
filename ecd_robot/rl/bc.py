"""Behaviour cloning of a task's policy head from demonstrations (the `bc` learner).

The actor is the multi-head SAC actor, so a cloned policy is an ordinary policy checkpoint and
every continual method's hooks apply unchanged. Two terms per row, each through the row's head:

- the mean: squared error of tanh(mu) against the demonstrated action (what the continual
  behaviour-cloning benchmark measured to work: 0.79-0.85 over CW10);
- the spread: log sigma is fitted, by a Gaussian likelihood with the mean held fixed, to the
  demonstrator's spread around tanh(mu) *in action space*. Continual World scores the
  *stochastic* policy, and the policy distillation's KL weighs every state by the old head's
  sigma; an untrained log-sigma head would make both meaningless.

Why action space: the exact likelihood of the squashed Gaussian is taken at atanh(a), and a
demonstrator's actions pile up at the box's edge (clipped to +-1), where atanh runs off; fitted
there, sigma came out above 1 (tests: log sigma ~ +1), a policy that flips its actions. Fitted
in action space, the policy's own action noise, sigma * (1 - tanh(mu)^2), is at most the
demonstrator's. log sigma is floored at `LOG_STD_FLOOR` in this fit: states the demonstrator
never varies would otherwise drive it towards -20, where the KL's 1/sigma^2 weight explodes.
"""

from __future__ import annotations

import math

import torch

from ecd_robot.errors import NonFiniteLossError
from ecd_robot.rl.hooks import UpdateHooks, autograd_actor_term
from ecd_robot.rl.replay import Batch
from ecd_robot.rl.sac import SAC

# A scripted expert saturates most actions at exactly +-1, where tanh(mu) only gets as mu runs
# off to infinity: the heads' weights grow without end and drag the shared trunk with them.
# Targets are held inside the box (tanh(mu) = 0.97 at mu = 2.1), 3% of a full step.
TARGET_LIMIT = 0.97
LOG_STD_FLOOR = -5.0  # the KL's default floor on a stored log sigma (ReplayConfig)
# The method hooks a cloning step applies (rl/hooks.py): it trains the actor alone, so there is
# no critic loss for `critic_loss` to add to.
CLONING_HOOKS = frozenset({"actor_kl", "actor_loss", "adjust_gradients", "after_step"})


def bc_losses(sac: SAC, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """(mean loss, spread loss) of the actor on a batch of demonstrated (obs, action, task)."""
    mu, log_std = sac.actor(batch.obs, batch.task)
    mean = torch.tanh(mu)
    target = batch.action.clamp(-TARGET_LIMIT, TARGET_LIMIT)
    mean_loss = (mean - target).square().sum(-1).mean()
    below = (LOG_STD_FLOOR - log_std).clamp_min(0.0)  # pulls an output under the floor back up
    log_std = log_std.clamp_min(LOG_STD_FLOOR)
    z = (target - mean.detach()) * torch.exp(-log_std)
    spread_loss = (0.5 * z.square() + log_std + below.square()).sum(-1).mean()
    return mean_loss, spread_loss


class BcStats:
    """Loss values of one cloning step (floats on demand: `.item()` syncs a GPU)."""

    def __init__(self, values: dict[str, torch.Tensor]) -> None:
        self.values = values

    def as_floats(self) -> dict[str, float]:
        return {k: float(v) for k, v in self.values.items()}


class BehaviourCloning:
    """One gradient step at a time on the SAC object's actor, with its Adam.

    Method hooks receive this object where SAC's learner would pass itself: it offers the same
    `actor`, `device`, `actor_params` and `loss_terms` (A-GEM's reference gradient).
    """

    def __init__(self, sac: SAC) -> None:
        self.sac = sac
        self.actor = sac.actor
        self.device = sac.device
        self.actor_params = sac.actor_params

    def loss_terms(self, batch: Batch) -> list[tuple[torch.Tensor, list[torch.nn.Parameter]]]:
        mean_loss, spread_loss = bc_losses(self.sac, batch)
        return [(mean_loss + spread_loss, self.actor_params)]

    def update(
        self, batch: Batch, hooks: UpdateHooks | None = None, progress: float | None = None
    ) -> BcStats:
        """One step; with `progress` (0 at a task's first step, 1 at its end) the learning rate
        follows a cosine from the configured one down to 0 over the task, so each task ends on
        a converged head: at a constant rate hammer's success swung 0.0-0.9 between evaluations
        500 steps apart."""
        if progress is not None:
            lr = self.sac.config.lr * 0.5 * (1.0 + math.cos(math.pi * progress))
            for group in self.sac.optimizer.param_groups:
                group["lr"] = lr
        mean_loss, spread_loss = bc_losses(self.sac, batch)
        total = mean_loss + spread_loss
        extra = {"bc_loss": mean_loss.detach(), "bc_spread_loss": spread_loss.detach()}
        if hooks is not None:
            method_loss = autograd_actor_term(hooks, self, batch)
            if method_loss is not None:
                extra["method_actor_loss"] = method_loss.detach()
                total = total + method_loss
        if not torch.isfinite(total.detach()):
            parts = extra
            bad = ", ".join(f"{k}={float(v.detach())}" for k, v in parts.items())
            raise NonFiniteLossError(f"non-finite behaviour-cloning loss ({bad})")
        self.sac.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if hooks is not None:
            hooks.adjust_gradients(self, batch)
        # Adam skips the critics and alphas: they have no gradient here.
        self.sac.optimizer.step()
        if hooks is not None:
            hooks.after_step(self)
        return BcStats(extra)
