"""The contract between a learner (SAC's update, behaviour cloning) and a continual method.

A method contributes to each update through five hooks, each with one meaning whichever learner
and update backend runs it (None: no extra term):

- `actor_kl(learner, batch) -> KlTerm | None`: the policy-distillation KL to an old policy,
  given as data so that the manual and compiled SAC backends can differentiate it by hand; the
  autograd backend and behaviour cloning add `term.loss(actor)`. The same term on every backend.
- `actor_loss(learner, batch) -> Tensor | None`: any other extra term of the actor loss, through
  autograd on every backend. It adds to the KL: a method may give both.
- `critic_loss(learner, batch) -> Tensor | None`: an extra term of the critic loss.
- `adjust_gradients(learner, batch)`: called with every gradient in `.grad`, before the
  optimiser step (A-GEM's projection).
- `after_step(learner)`: called right after the optimiser step, to constrain the step itself
  (PackNet restores the weights other tasks own; GPM projects Adam's step, which a projected
  gradient alone does not keep off the old tasks' subspace: Adam rescales each coordinate).

A learner lists the hooks it applies (`sac.BACKEND_HOOKS` per update backend, `bc.CLONING_HOOKS`);
a method that implements one its learner does not apply is refused when it is made
(`ContinualMethod.check_config`), never silently left out of the update.
"""

from __future__ import annotations

from typing import Protocol

import torch

from ecd_robot.rl.networks import MultiHeadActor
from ecd_robot.rl.policy_kl import KlTerm
from ecd_robot.rl.replay import Batch

HOOKS = ("actor_kl", "actor_loss", "critic_loss", "adjust_gradients", "after_step")


class Learner(Protocol):
    """What a hook may use of the learner that calls it (SAC, or behaviour cloning)."""

    actor: MultiHeadActor
    device: torch.device
    actor_params: list[torch.nn.Parameter]

    def loss_terms(self, batch: Batch) -> list[tuple[torch.Tensor, list[torch.nn.Parameter]]]:
        """(loss, the parameters it trains) pairs of the learner's own losses on `batch`."""
        ...


class UpdateHooks(Protocol):
    """What a continual method may contribute to one update (see the module docstring)."""

    def actor_kl(self, learner: Learner, batch: Batch) -> KlTerm | None: ...

    def actor_loss(self, learner: Learner, batch: Batch) -> torch.Tensor | None: ...

    def critic_loss(self, learner: Learner, batch: Batch) -> torch.Tensor | None: ...

    def adjust_gradients(self, learner: Learner, batch: Batch) -> None: ...

    def after_step(self, learner: Learner) -> None: ...


def autograd_actor_term(hooks: UpdateHooks, learner: Learner, batch: Batch) -> torch.Tensor | None:
    """The method's extra actor loss for a learner that differentiates by autograd: the KL term
    through autograd plus `actor_loss`; None when the method adds neither."""
    term = hooks.actor_kl(learner, batch)
    kl = None if term is None else term.loss(learner.actor)
    other = hooks.actor_loss(learner, batch)
    if kl is None:
        return other
    return kl if other is None else kl + other
