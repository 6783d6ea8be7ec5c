"""The SAC losses and their gradients written out by hand, without an autograd graph.

At batch 128 with 256-wide layers the GEMMs of an update are ~6 ms on one CPU core, and eager
autograd adds about as much again in per-op bookkeeping (~2,200 ATen calls per update). Here each
layer's backward is the same ATen kernels autograd would run (addmm/mm, native_layer_norm_backward,
tanh_backward, leaky_relu_backward), called directly: about 300 calls per update.

By itself that saves only a few percent: the time outside the GEMMs is mostly the elementwise
kernels, not autograd. What pays is that a graph-free function compiles cleanly: torch.compile
fuses those elementwise ops (`compiled_sac_gradients`, ~1.27x the updates/s of autograd on the
2-core CPU; bench/sac_throughput.py).

`sac_gradients` returns exactly what `SAC.sac_losses` + autograd give (the tests compare every
parameter's gradient); `SAC.update` uses it when `SACConfig.update_backend` is manual or compiled
and differentiates the policy-distillation KL by hand too (`kl_gradients`); other methods'
extra loss terms still go through autograd.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ecd_robot.rl.networks import LOG_2, LOG_SQRT_2PI

aten = torch.ops.aten


@dataclass
class TrunkCache:
    """What a trunk's backward needs from its forward."""

    x: torch.Tensor
    z1: torch.Tensor
    mean: torch.Tensor
    rstd: torch.Tensor
    h1: torch.Tensor
    hidden: list[tuple[torch.Tensor, torch.Tensor]]  # (layer input, pre-activation) per layer
    out: torch.Tensor


def _layers(trunk: nn.Sequential) -> tuple[nn.Linear, nn.LayerNorm, list[tuple[nn.Linear, float]]]:
    first, norm = trunk[0], trunk[1]
    rest = [(trunk[i], trunk[i + 1].negative_slope) for i in range(3, len(trunk), 2)]
    return first, norm, rest


def trunk_forward(trunk: nn.Sequential, x: torch.Tensor) -> TrunkCache:
    """Dense -> LayerNorm -> tanh -> (Dense -> leaky ReLU)*, keeping what backward needs."""
    first, norm, rest = _layers(trunk)
    z1 = torch.addmm(first.bias, x, first.weight.t())
    n, mean, rstd = aten.native_layer_norm(
        z1, norm.normalized_shape, norm.weight, norm.bias, norm.eps
    )
    h = torch.tanh(n)
    h1, hidden = h, []
    for layer, slope in rest:
        z = torch.addmm(layer.bias, h, layer.weight.t())
        hidden.append((h, z))
        h = nn.functional.leaky_relu(z, slope)
    return TrunkCache(x, z1, mean, rstd, h1, hidden, h)


def trunk_backward(
    trunk: nn.Sequential, cache: TrunkCache, grad_out: torch.Tensor, params: bool, inputs: bool
) -> tuple[torch.Tensor | None, list[torch.Tensor]]:
    """(d input or None, parameter grads in `trunk.parameters()` order, or [] if not asked)."""
    first, norm, rest = _layers(trunk)
    dh, grads = grad_out, []
    for (layer, slope), (h_in, z) in zip(reversed(rest), reversed(cache.hidden), strict=True):
        dz = aten.leaky_relu_backward(dh, z, slope, False)
        if params:
            grads += [dz.sum(0), dz.t().mm(h_in)]  # reversed below: (weight, bias)
        dh = dz.mm(layer.weight)
    dn = aten.tanh_backward(dh, cache.h1)
    dz1, dg, db = aten.native_layer_norm_backward(
        dn, cache.z1, norm.normalized_shape, cache.mean, cache.rstd, norm.weight, norm.bias,
        [True, params, params],
    )  # fmt: skip
    dx = dz1.mm(first.weight) if inputs else None
    if params:
        grads += [db, dg, dz1.sum(0), dz1.t().mm(cache.x)]
        grads.reverse()
    return dx, grads


@dataclass(frozen=True)
class Heads:
    """Which head each row uses. `single` (a 1-element index) is set when every row uses the
    same head, the usual case (Continual World's buffer holds one task): then only that head's
    columns are computed. Built outside any compiled region (it inspects the data)."""

    rows: torch.Tensor
    task: torch.Tensor
    single: torch.Tensor | None

    @staticmethod
    def of(task: torch.Tensor) -> Heads:
        uniform = bool((task == task[0]).all())
        rows = torch.arange(len(task), device=task.device)
        return Heads(rows, task, task[:1].clone() if uniform else None)


def _head_slice(head: nn.Linear, heads: Heads, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The single head's (weight, bias): rows [t * width, (t + 1) * width) of the layer."""
    hidden = head.weight.shape[1]
    weight = head.weight.view(-1, width, hidden).index_select(0, heads.single)[0]
    bias = head.bias.view(-1, width).index_select(0, heads.single)[0]
    return weight, bias


def head_forward(head: nn.Linear, h: torch.Tensor, heads: Heads, width: int) -> torch.Tensor:
    """Each row's `width` outputs of its task's head."""
    if heads.single is not None:
        weight, bias = _head_slice(head, heads, width)
        return torch.addmm(bias, h, weight.t())
    out = torch.addmm(head.bias, h, head.weight.t())
    return out.view(len(h), -1, width)[heads.rows, heads.task]


def head_backward(
    head: nn.Linear, h: torch.Tensor, heads: Heads, grad_sel: torch.Tensor, params: bool
):
    """(d h, [d weight, d bias] or []) for `head_forward`'s output gradient `grad_sel`."""
    width = grad_sel.shape[1]
    if heads.single is not None:
        weight, _ = _head_slice(head, heads, width)
        dh = grad_sel.mm(weight)
        if not params:
            return dh, []
        d_weight = torch.zeros_like(head.weight).view(-1, width, h.shape[1])
        d_weight.index_copy_(0, heads.single, grad_sel.t().mm(h).unsqueeze(0))
        d_bias = torch.zeros_like(head.bias).view(-1, width)
        d_bias.index_copy_(0, heads.single, grad_sel.sum(0).unsqueeze(0))
        return dh, [d_weight.view_as(head.weight), d_bias.view_as(head.bias)]
    grad_out = h.new_zeros(len(h), head.out_features // width, width)
    grad_out[heads.rows, heads.task] = grad_sel
    grad_out = grad_out.view(len(h), -1)
    dh = grad_out.mm(head.weight)
    return dh, ([grad_out.t().mm(h), grad_out.sum(0)] if params else [])


@dataclass
class Gradients:
    """Loss values and the gradient of every parameter, in each module's parameters() order."""

    critic_loss: torch.Tensor
    actor_loss: torch.Tensor
    alpha_loss: torch.Tensor
    actor: list[torch.Tensor]
    critic1: list[torch.Tensor]
    critic2: list[torch.Tensor]
    log_alpha: torch.Tensor


def _critic_forward(critic, obs, action, heads: Heads):
    cache = trunk_forward(critic.trunk, torch.cat([obs, action], dim=-1))
    q = head_forward(critic.head, cache.out, heads, 1).squeeze(-1)
    return q, cache


def _critic_backward(critic, cache, heads: Heads, grad_q, params: bool, inputs: bool):
    dh, head_grads = head_backward(critic.head, cache.out, heads, grad_q.unsqueeze(-1), params)
    dx, trunk_grads = trunk_backward(critic.trunk, cache, dh, params, inputs)
    return dx, trunk_grads + head_grads


def _actor_forward(actor, obs, heads: Heads):
    spec = actor.spec
    cache = trunk_forward(actor.trunk, obs)
    mu = head_forward(actor.mu, cache.out, heads, spec.action_dim)
    raw_log_std = head_forward(actor.log_std, cache.out, heads, spec.action_dim)
    log_std = raw_log_std.clamp(spec.log_std_min, spec.log_std_max)
    return mu, raw_log_std, log_std, cache


def _squashed_sample(mu, log_std, noise):
    """tanh(u), its log-prob (as MultiHeadActor.sample) and the std, for u = mu + std * noise."""
    std = log_std.exp()
    u = mu + std * noise
    gauss = (-0.5 * noise.square() - log_std - LOG_SQRT_2PI).sum(-1)
    squash = (2.0 * (LOG_2 - u - nn.functional.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), gauss - squash, std


@torch.no_grad()
def sac_gradients(
    sac, batch, heads: Heads, next_noise: torch.Tensor, noise: torch.Tensor
) -> Gradients:
    """The three SAC losses on `batch` and their gradients (same maths as SAC.sac_losses).

    `next_noise` / `noise` are the unit Gaussian draws for the next-state and current actions."""
    cfg, spec = sac.config, sac.spec
    task, n = batch.task, len(batch.obs)
    alpha = sac.log_alpha[task].exp()

    # Bellman target: next action from the current actor, min of the two target critics.
    mu_n, _, log_std_n, _ = _actor_forward(sac.actor, batch.next_obs, heads)
    next_action, next_logp, _ = _squashed_sample(mu_n, log_std_n, next_noise)
    q_next = torch.min(
        _critic_forward(sac.target1, batch.next_obs, next_action, heads)[0],
        _critic_forward(sac.target2, batch.next_obs, next_action, heads)[0],
    )
    backup = batch.reward + cfg.gamma * (1.0 - batch.done) * (q_next - alpha * next_logp)

    # Critic loss: sum of the two mean squared errors.
    q1, cache1 = _critic_forward(sac.critic1, batch.obs, batch.action, heads)
    q2, cache2 = _critic_forward(sac.critic2, batch.obs, batch.action, heads)
    err1, err2 = q1 - backup, q2 - backup
    critic_loss = err1.square().mean() + err2.square().mean()
    _, critic1_grads = _critic_backward(sac.critic1, cache1, heads, err1 * (2.0 / n), True, False)
    _, critic2_grads = _critic_backward(sac.critic2, cache2, heads, err2 * (2.0 / n), True, False)

    # Actor loss: mean(alpha logp - min Q(s, a~)), gradients into the actor only.
    mu, raw_log_std, log_std, actor_cache = _actor_forward(sac.actor, batch.obs, heads)
    action, logp, std = _squashed_sample(mu, log_std, noise)
    qa1, qa_cache1 = _critic_forward(sac.critic1, batch.obs, action, heads)
    qa2, qa_cache2 = _critic_forward(sac.critic2, batch.obs, action, heads)
    actor_loss = (alpha * logp - torch.min(qa1, qa2)).mean()
    first = qa1 <= qa2  # torch.min's gradient goes to the first argument on ties
    grad_q = torch.full_like(qa1, -1.0 / n)
    zero = torch.zeros_like(grad_q)
    d_in1, _ = _critic_backward(
        sac.critic1, qa_cache1, heads, torch.where(first, grad_q, zero), False, True
    )
    d_in2, _ = _critic_backward(
        sac.critic2, qa_cache2, heads, torch.where(first, zero, grad_q), False, True
    )
    d_action = (d_in1 + d_in2)[:, spec.obs_dim :]
    d_logp = (alpha / n).unsqueeze(-1)
    # d logp / du = 2 tanh(u) (the squash correction); d tanh(u) / du = 1 - tanh(u)^2.
    d_u = d_action * (1.0 - action.square()) + d_logp * 2.0 * action
    in_range = (raw_log_std >= spec.log_std_min) & (raw_log_std <= spec.log_std_max)
    d_log_std = (d_u * std * noise - d_logp) * in_range
    h = actor_cache.out
    dh_mu, mu_grads = head_backward(sac.actor.mu, h, heads, d_u, True)
    dh_ls, ls_grads = head_backward(sac.actor.log_std, h, heads, d_log_std, True)
    _, trunk_grads = trunk_backward(sac.actor.trunk, actor_cache, dh_mu + dh_ls, True, False)

    # Alpha loss: -mean(log_alpha[task] (logp + target entropy)).
    per_row = -(logp + sac.target_entropy) / n
    alpha_loss = (sac.log_alpha[task] * per_row).sum()
    d_log_alpha = torch.zeros_like(sac.log_alpha).index_add_(0, task, per_row)
    return Gradients(
        critic_loss, actor_loss, alpha_loss, trunk_grads + mu_grads + ls_grads,
        critic1_grads, critic2_grads, d_log_alpha,
    )  # fmt: skip


@torch.no_grad()
def kl_gradients(actor, term, heads: Heads) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """`term.loss(actor)` (a KlTerm) and its gradient for every actor parameter, by hand."""
    n = len(term.obs)
    mu_new, raw_log_std, log_std_new, cache = _actor_forward(actor, term.obs, heads)
    log_std_old = term.log_std_old.clamp_min(term.log_std_floor)
    var_new, var_old = (2.0 * log_std_new).exp(), (2.0 * log_std_old).exp()
    diff = mu_new - term.mu_old
    if term.direction == "old_new":  # KL(old || new): the new Gaussian is the second argument
        kl = log_std_new - log_std_old + (var_old + diff.square()) / (2.0 * var_new) - 0.5
        d_mu = diff / var_new
        d_log_std = 1.0 - (var_old + diff.square()) / var_new
    elif term.direction == "new_old":
        kl = log_std_old - log_std_new + (var_new + diff.square()) / (2.0 * var_old) - 0.5
        d_mu = diff / var_old
        d_log_std = var_new / var_old - 1.0
    else:
        raise ValueError(f"unknown KL direction {term.direction!r}")
    scale = term.weight / n
    in_range = (raw_log_std >= actor.spec.log_std_min) & (raw_log_std <= actor.spec.log_std_max)
    h = cache.out
    dh_mu, mu_grads = head_backward(actor.mu, h, heads, d_mu * scale, True)
    dh_ls, ls_grads = head_backward(actor.log_std, h, heads, d_log_std * scale * in_range, True)
    _, trunk_grads = trunk_backward(actor.trunk, cache, dh_mu + dh_ls, True, False)
    return term.weight * kl.sum(-1).mean(), trunk_grads + mu_grads + ls_grads


_COMPILED = None
_COMPILED_KL = None


def compiled_sac_gradients():
    """`sac_gradients` compiled once per process (graphs are shared by every SAC instance of the
    same architecture and batch shape: parameters are graph inputs, not constants)."""
    global _COMPILED
    if _COMPILED is None:
        _COMPILED = torch.compile(sac_gradients, fullgraph=True, dynamic=False)
    return _COMPILED


def compiled_kl_gradients():
    """`kl_gradients` compiled once per process, like `compiled_sac_gradients`."""
    global _COMPILED_KL
    if _COMPILED_KL is None:
        _COMPILED_KL = torch.compile(kl_gradients, fullgraph=True, dynamic=False)
    return _COMPILED_KL
