"""Multi-head SAC (Spinning Up / Continual World flavour) with a per-task auto-tuned alpha.

All three losses are computed from the same pre-update parameters, as Continual World's single
gradient tape does. A continual method can add loss terms and rewrite gradients through
`UpdateHooks` (rl/hooks.py) without touching this file; every update backend applies all five
hooks with the same meaning.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from dataclasses import dataclass, field

import numpy as np
import torch

from ecd_robot.errors import ConfigError, NonFiniteLossError
from ecd_robot.rl.hooks import HOOKS, UpdateHooks, autograd_actor_term
from ecd_robot.rl.manual_grad import (
    Layout,
    compiled_kl_gradients,
    compiled_sac_gradients,
    kl_gradients,
    sac_gradients,
)
from ecd_robot.rl.networks import MultiHeadActor, MultiHeadCritic, NetworkSpec
from ecd_robot.rl.optim import adam_step
from ecd_robot.rl.replay import Batch
from ecd_robot.rl.settings import UPDATE_BACKENDS, SACConfig, auto_update_backend, cw_target_entropy

log = logging.getLogger(__name__)

# The method hooks `SAC.update` applies under each backend: all of them, with one meaning
# (rl/hooks.py). The manual/compiled backends differentiate `actor_kl` by hand, the rest of the
# terms through autograd.
BACKEND_HOOKS: dict[str, frozenset[str]] = {b: frozenset(HOOKS) for b in UPDATE_BACKENDS}


def _accumulate(grads: list[torch.Tensor], more) -> None:
    """grads[i] += more[i] where a gradient exists."""
    for i, g in enumerate(more):
        if g is not None:
            grads[i] = grads[i] + g


@dataclass
class UpdateStats:
    """Loss values of one update, as floats (computed lazily: `.item()` syncs a GPU)."""

    critic_loss: torch.Tensor
    actor_loss: torch.Tensor
    alpha_loss: torch.Tensor
    extra: dict[str, torch.Tensor] = field(default_factory=dict)

    def as_floats(self) -> dict[str, float]:
        out = {
            "critic_loss": float(self.critic_loss),
            "actor_loss": float(self.actor_loss),
            "alpha_loss": float(self.alpha_loss),
        }
        out.update({k: float(v) for k, v in self.extra.items()})
        return out


class SAC:
    """Actor, twin critics with polyak targets, and one log-alpha per task head."""

    def __init__(self, spec: NetworkSpec, config: SACConfig, device: str = "cpu") -> None:
        self.spec = spec
        if config.update_backend == "auto":  # a run's config arrives resolved (registry)
            config = dataclasses.replace(config, update_backend=auto_update_backend())
        self.config = config
        self.device = torch.device(device)
        self.actor = MultiHeadActor(spec).to(self.device)
        self.critic1 = MultiHeadCritic(spec).to(self.device)
        self.critic2 = MultiHeadCritic(spec).to(self.device)
        self.target1 = copy.deepcopy(self.critic1).requires_grad_(False)
        self.target2 = copy.deepcopy(self.critic2).requires_grad_(False)
        self.log_alpha = torch.nn.Parameter(
            torch.full((spec.num_tasks,), config.init_log_alpha, device=self.device)
        )
        self.target_entropy = (
            config.target_entropy
            if config.target_entropy is not None
            else cw_target_entropy(spec.action_dim)
        )
        self.actor_params = list(self.actor.parameters())
        self.critic1_params = list(self.critic1.parameters())
        self.critic2_params = list(self.critic2.parameters())
        self.target1_params = list(self.target1.parameters())
        self.target2_params = list(self.target2.parameters())
        self.critic_params = self.critic1_params + self.critic2_params
        self._target_params = self.target1_params + self.target2_params
        self.layout = Layout.of(spec, self.actor.trunk, config.gamma, self.target_entropy)
        self._compiled_ok: bool | None = None  # the compiled backend: untried / works / failed
        self._make_optimizers()

    def _make_optimizers(self) -> None:
        # One Adam over everything, as Continual World has. The fused kernel is measured ~2.7x
        # faster than the foreach one on the 2-core CPU (bench/sac_throughput.py).
        params = [*self.actor_params, *self.critic_params, self.log_alpha]
        self.optimizer = torch.optim.Adam(params, lr=self.config.lr, fused=True)

    def reset_optimizers(self) -> None:
        """Forget Adam's moment estimates (Continual World does this at every task switch)."""
        self._make_optimizers()

    def reset_critics(self) -> None:
        spec = self.spec
        for critic, target in ((self.critic1, self.target1), (self.critic2, self.target2)):
            critic.load_state_dict(MultiHeadCritic(spec).to(self.device).state_dict())
            target.load_state_dict(critic.state_dict())

    def alpha(self, task: torch.Tensor) -> torch.Tensor:
        return self.log_alpha[task].exp()

    def sac_losses(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(critic, actor, alpha) SAC losses on `batch`, each row through its own task's head."""
        cfg = self.config
        task = batch.task
        alpha = self.alpha(task).detach()
        with torch.no_grad():
            next_action, next_logp = self.actor.sample(batch.next_obs, task)
            q_next = torch.min(
                self.target1(batch.next_obs, next_action, task),
                self.target2(batch.next_obs, next_action, task),
            )
            backup = batch.reward + cfg.gamma * (1.0 - batch.done) * (q_next - alpha * next_logp)
        q1 = self.critic1(batch.obs, batch.action, task)
        q2 = self.critic2(batch.obs, batch.action, task)
        critic_loss = (q1 - backup).square().mean() + (q2 - backup).square().mean()

        action, logp = self.actor.sample(batch.obs, task)
        q_pi = torch.min(
            self.critic1(batch.obs, action, task), self.critic2(batch.obs, action, task)
        )
        actor_loss = (alpha * logp - q_pi).mean()
        alpha_loss = -(self.log_alpha[task] * (logp.detach() + self.target_entropy)).mean()
        return critic_loss, actor_loss, alpha_loss

    def loss_terms(self, batch: Batch) -> list[tuple[torch.Tensor, list[torch.nn.Parameter]]]:
        """(loss, the parameters it trains) pairs on `batch`: what A-GEM projects against."""
        critic_loss, actor_loss, _ = self.sac_losses(batch)
        return [(actor_loss, self.actor_params), (critic_loss, self.critic_params)]

    def update(self, batch: Batch, hooks: UpdateHooks | None = None) -> UpdateStats:
        """One gradient step on actor, critics and alpha from `batch`."""
        if self.config.update_backend != "autograd":
            return self._update_manual(batch, hooks)
        critic_loss, actor_loss, alpha_loss = self.sac_losses(batch)
        extra: dict[str, torch.Tensor] = {}
        total_actor, total_critic = actor_loss, critic_loss
        if hooks is not None:
            extra_actor = autograd_actor_term(hooks, self, batch)
            if extra_actor is not None:
                extra["method_actor_loss"] = extra_actor.detach()
                total_actor = total_actor + extra_actor
            extra_critic = hooks.critic_loss(self, batch)
            if extra_critic is not None:
                extra["method_critic_loss"] = extra_critic.detach()
                total_critic = total_critic + extra_critic

        total = total_actor.detach() + total_critic.detach() + alpha_loss.detach()
        if not torch.isfinite(total):
            # Checked before any gradient step, so the weights are still those that produced it.
            parts = {"critic": critic_loss, "actor": actor_loss, "alpha": alpha_loss, **extra}
            bad = ", ".join(f"{k}={float(v.detach())}" for k, v in parts.items())
            raise NonFiniteLossError(f"non-finite SAC loss ({bad})")

        # The actor loss reaches the critics' weights through Q(s, pi(s)); ask autograd only for
        # the actor's gradients there, so the critics learn from their own loss alone.
        actor_grads = torch.autograd.grad(total_actor, self.actor_params)
        self.optimizer.zero_grad(set_to_none=True)
        (total_critic + alpha_loss).backward()
        for p, g in zip(self.actor_params, actor_grads, strict=True):
            p.grad = g
        if hooks is not None:
            hooks.adjust_gradients(self, batch)
        self.optimizer.step()
        if hooks is not None:
            hooks.after_step(self)
        with torch.no_grad():
            targets = self._target_params
            torch._foreach_lerp_(targets, self.critic_params, 1.0 - self.config.polyak)
        return UpdateStats(critic_loss.detach(), actor_loss.detach(), alpha_loss.detach(), extra)

    def _update_manual(self, batch: Batch, hooks: UpdateHooks | None) -> UpdateStats:
        """`update` with the SAC (and KL) gradients from manual_grad; any other extra loss term
        of a method goes through autograd and is added to them."""
        if self.actor.normalises:
            raise ConfigError(
                "the manual/compiled SAC gradients assume an actor without an input map; use "
                "--update-backend autograd with a normalising network"
            )
        n, a = len(batch.obs), self.spec.action_dim
        # The same two draws, in the same order, as sac_losses' two actor.sample calls.
        next_noise = torch.randn((n, a), device=self.device)
        noise = torch.randn((n, a), device=self.device)
        grads = self._manual_gradients(batch, next_noise, noise)
        extra: dict[str, torch.Tensor] = {}
        actor_grads, critic_grads = grads.actor, grads.critic1 + grads.critic2
        if hooks is not None:
            self._add_method_terms(hooks, batch, actor_grads, critic_grads, extra)
        finite = grads.finite
        if extra:
            finite = finite & torch.isfinite(sum(extra.values()))
        if not finite:
            parts = {"critic": grads.critic_loss, "actor": grads.actor_loss, **extra}
            parts["alpha"] = grads.alpha_loss
            bad = ", ".join(f"{k}={float(v)}" for k, v in parts.items())
            raise NonFiniteLossError(f"non-finite SAC loss ({bad})")
        for p, g in zip(self.actor_params, actor_grads, strict=True):
            p.grad = g
        for p, g in zip(self.critic_params, critic_grads, strict=True):
            p.grad = g
        self.log_alpha.grad = grads.log_alpha
        if hooks is not None:
            hooks.adjust_gradients(self, batch)
        adam_step(self.optimizer)
        if hooks is not None:
            hooks.after_step(self)
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self.critic_params, 1.0 - self.config.polyak)
        return UpdateStats(grads.critic_loss, grads.actor_loss, grads.alpha_loss, extra)

    def _add_method_terms(self, hooks, batch, actor_grads, critic_grads, extra) -> None:
        """A method's extra loss terms, added to the manual gradients in place: the KL term
        (`actor_kl`, given as data) differentiated by hand, `actor_loss` and `critic_loss`
        through autograd. The same hooks, called in the same order, as the autograd backend."""
        term = hooks.actor_kl(self, batch)
        if term is not None:
            compiled = self.config.update_backend == "compiled" and self._compiled_ok
            kl = compiled_kl_gradients if compiled else kl_gradients
            extra["method_actor_loss"], more = kl(self, term)
            _accumulate(actor_grads, more)
        for name, loss, params, grads in (
            ("method_actor_loss", hooks.actor_loss(self, batch), self.actor_params, actor_grads),
            (
                "method_critic_loss",
                hooks.critic_loss(self, batch),
                self.critic_params,
                critic_grads,
            ),
        ):
            if loss is not None:
                # The KL's value and an actor_loss add up, as they do under autograd.
                extra[name] = extra[name] + loss.detach() if name in extra else loss.detach()
                _accumulate(grads, torch.autograd.grad(loss, params, allow_unused=True))

    def _manual_gradients(self, batch: Batch, next_noise: torch.Tensor, noise: torch.Tensor):
        if self.config.update_backend == "compiled" and self._compiled_ok is not False:
            try:
                grads = compiled_sac_gradients(self, batch, next_noise, noise)
            except Exception as exc:
                if self._compiled_ok:  # it worked before: a real error, not a compiler problem
                    raise
                # No working compiler (e.g. no C++ toolchain): same gradients, uncompiled.
                log.warning("torch.compile failed (%s); using the uncompiled manual gradients", exc)
                self._compiled_ok = False
            else:
                self._compiled_ok = True
                return grads
        return sac_gradients(self, batch, next_noise, noise)

    @torch.no_grad()
    def act(self, obs: np.ndarray, task: int, deterministic: bool = False) -> np.ndarray:
        """One action for one observation, through head `task`."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(0)
        task_t = torch.tensor([task], device=self.device)
        action, _ = self.actor.sample(obs_t, task_t, deterministic=deterministic)
        return action[0].cpu().numpy()

    def state_dict(self) -> dict[str, object]:
        """Weights, targets, alphas and optimiser states (tensors only: loads weights_only)."""
        return {
            "actor": self.actor.state_dict(),
            "critic1": self.critic1.state_dict(),
            "critic2": self.critic2.state_dict(),
            "target1": self.target1.state_dict(),
            "target2": self.target2.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        for name in ("actor", "critic1", "critic2", "target1", "target2"):
            getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.optimizer.load_state_dict(state["optimizer"])
