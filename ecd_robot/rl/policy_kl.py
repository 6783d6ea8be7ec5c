"""Uncertainty-based policy distillation (paper Eqs. 6-10): the KL to an old policy.

The new policy is pulled towards the old one on memory states by the closed-form KL between
their pre-tanh diagonal Gaussians. KL is invariant under the shared tanh squashing, so this is
the exact KL of the squashed action distributions too. The old Gaussian is stored with the
memory, so old networks need not be kept.

Here in `rl/`, not `distill/`, because the term is part of the update contract (`rl/hooks.py`):
every learner applies a method's `KlTerm`, and the manual backend differentiates it by hand
(`manual_grad.kl_gradients`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ecd_robot.rl.networks import MultiHeadActor


def gaussian_kl(
    mu_p: torch.Tensor, log_std_p: torch.Tensor, mu_q: torch.Tensor, log_std_q: torch.Tensor
) -> torch.Tensor:
    """KL(N(mu_p, sigma_p) || N(mu_q, sigma_q)) per row, summed over action dimensions (Eq. 9)."""
    var_p = (2.0 * log_std_p).exp()
    var_q = (2.0 * log_std_q).exp()
    per_dim = log_std_q - log_std_p + (var_p + (mu_p - mu_q).square()) / (2.0 * var_q) - 0.5
    return per_dim.sum(-1)


def per_state_kl(
    actor: MultiHeadActor,
    obs: torch.Tensor,
    task: torch.Tensor,
    mu_old: torch.Tensor,
    log_std_old: torch.Tensor,
    direction: str = "old_new",
    log_std_floor: float = -5.0,
) -> torch.Tensor:
    """The KL between the stored old policy and the current one per row, each row through its
    own head.

    `direction="old_new"` is the paper's KL(old || new) (Eq. 8); `"new_old"` is KL(new || old),
    which weights mean errors by the *old* policy's confidence. The stored log sigma is floored
    (SAC lets it reach -20, which would make the penalty explode at weight 1e4).
    """
    mu_new, log_std_new = actor(obs, task)
    log_std_old = log_std_old.clamp_min(log_std_floor)
    if direction == "old_new":
        return gaussian_kl(mu_old, log_std_old, mu_new, log_std_new)
    if direction == "new_old":
        return gaussian_kl(mu_new, log_std_new, mu_old, log_std_old)
    raise ValueError(f"unknown KL direction {direction!r}")


@dataclass(frozen=True)
class KlTerm:
    """One update's distillation term as data: `weight` times the mean `per_state_kl` of these
    rows. Given as data (not a loss tensor) so an update can differentiate it without autograd."""

    obs: torch.Tensor
    task: torch.Tensor
    mu_old: torch.Tensor
    log_std_old: torch.Tensor
    weight: float
    direction: str = "old_new"
    log_std_floor: float = -5.0

    def loss(self, actor: MultiHeadActor) -> torch.Tensor:
        """The term through autograd."""
        kl = per_state_kl(
            actor, self.obs, self.task, self.mu_old, self.log_std_old,
            direction=self.direction, log_std_floor=self.log_std_floor,
        )  # fmt: skip
        return self.weight * kl.mean()
