"""The SAC losses and their gradients written out by hand, without an autograd graph.

At batch 128 with 256-wide layers the GEMMs of an update are ~6 ms on one CPU core; eager autograd
adds about as much again in per-op bookkeeping. Here each layer's backward is written with the
ATen kernels autograd would run, on plain tensors, so the whole update is one graph-free function
that `torch.compile` fuses (`compiled_sac_gradients`; bench/sac_throughput.py measures it).

What makes it faster than autograd's graph, beyond the fusion:
- Rows that go through the same weights go through together: the actor runs once on
  [obs; next_obs], each critic once on [(s, a); (s, pi(s))]. A critic's backward is one pass over
  both halves: its weight gradients come from the first half (the critic loss) and the input
  gradient from the second (the actor loss), so critics never learn from the actor loss.
- One-head batches (Continual World's buffer holds one task) compute only that head's columns.
- Functions take the networks' parameters as flat tensor lists (`Layout` describes them), so the
  compiled function's guards check tensors only, not modules.

`sac_gradients` returns what `SAC.sac_losses` + autograd give (tests compare every parameter's
gradient); `SAC.update` uses it when `SACConfig.update_backend` is manual or compiled, and
differentiates the policy-distillation KL by hand too (`kl_gradients`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from ecd_robot.rl.networks import LOG_2, LOG_SQRT_2PI, NetworkSpec
from ecd_robot.rl.policy_kl import KlTerm
from ecd_robot.rl.replay import Batch

aten = torch.ops.aten

# How the update is compiled (each measured in the same process, bench/sac_throughput.py):
# - Inductor's vectorised CPU tanh (Sleef, 1 ulp) is ~2.5x slower than 2 / (1 + exp(-2x)) - 1,
#   whose error is ~1e-7 absolute: harmless after a LayerNorm; the gradient tests still hold.
# - A C++ wrapper instead of Python around the ~50 GEMMs and ~40 fused kernels.
# - No pattern matching: its CPU rewrite of `mm + bias` into addmm makes every layer copy its
#   bias into the output before the GEMM; added in the next fused kernel it costs nothing.
COMPILE_OPTIONS = {"cpp.use_decompose_tanh": True, "cpp_wrapper": True, "pattern_matcher": False}


@dataclass(frozen=True)
class Layout:
    """Shapes and constants of the networks and the SAC losses (everything but tensors)."""

    obs_dim: int
    action_dim: int
    hidden_layers: int
    log_std_min: float
    log_std_max: float
    gamma: float
    target_entropy: float
    norm_eps: float  # the trunk's LayerNorm
    slope: float  # ... and its leaky ReLUs' negative slope

    @staticmethod
    def of(spec: NetworkSpec, trunk: nn.Sequential, gamma: float, target_entropy: float) -> Layout:
        """The layout of networks built by `make_trunk` (actor and critics alike)."""
        slope = trunk[4].negative_slope if len(trunk) > 4 else 0.01  # no hidden layer: unused
        return Layout(
            spec.obs_dim, spec.action_dim, spec.hidden_layers, spec.log_std_min,
            spec.log_std_max, gamma, target_entropy, trunk[1].eps, slope,
        )  # fmt: skip


class Trunk(NamedTuple):
    """A trunk's parameters in `nn.Sequential.parameters()` order."""

    first_w: torch.Tensor
    first_b: torch.Tensor
    norm_w: torch.Tensor
    norm_b: torch.Tensor
    hidden: list[tuple[torch.Tensor, torch.Tensor]]


class Critic(NamedTuple):
    trunk: Trunk
    head_w: torch.Tensor
    head_b: torch.Tensor


class Actor(NamedTuple):
    trunk: Trunk
    mu_w: torch.Tensor
    mu_b: torch.Tensor
    log_std_w: torch.Tensor
    log_std_b: torch.Tensor


def _trunk_size(layout: Layout) -> int:
    """Parameters of a trunk: input layer and LayerNorm (2 each), then 2 per hidden layer."""
    return 4 + 2 * (layout.hidden_layers - 1)


def _trunk(params: list[torch.Tensor], layout: Layout) -> Trunk:
    hidden = [(params[i], params[i + 1]) for i in range(4, _trunk_size(layout), 2)]
    return Trunk(params[0], params[1], params[2], params[3], hidden)


def critic_of(params: list[torch.Tensor], layout: Layout) -> Critic:
    """A MultiHeadCritic's `parameters()`, named."""
    k = _trunk_size(layout)
    return Critic(_trunk(params, layout), params[k], params[k + 1])


def actor_of(params: list[torch.Tensor], layout: Layout) -> Actor:
    """A MultiHeadActor's `parameters()`, named."""
    k = _trunk_size(layout)
    return Actor(_trunk(params, layout), *params[k : k + 4])


@dataclass
class Heads:
    """Which head each row uses. `single` (a 1-element index) is set when every row uses the
    same head, the usual case: then only that head's columns are computed."""

    task: torch.Tensor
    single: torch.Tensor | None

    @staticmethod
    def single_head(task: torch.Tensor) -> torch.Tensor | None:
        """`task[:1]` when all rows share a head, else None. Inspects the data, so it runs outside
        any compiled region."""
        return task[:1].clone() if bool((task == task[0]).all()) else None

    @staticmethod
    def of(task: torch.Tensor) -> Heads:
        return Heads(task, Heads.single_head(task))

    def twice(self) -> Heads:
        """The heads of the rows stacked twice ([x; y] with x and y of the same tasks)."""
        return Heads(torch.cat([self.task, self.task]), self.single)


@dataclass
class TrunkCache:
    """What a trunk's backward needs from its forward."""

    x: torch.Tensor
    z1: torch.Tensor
    mean: torch.Tensor
    rstd: torch.Tensor
    h1: torch.Tensor
    outs: list[torch.Tensor]  # each hidden layer's output (after the leaky ReLU)

    def rows(self, n: int) -> TrunkCache:
        """The cache of the first n rows."""
        return TrunkCache(
            self.x[:n], self.z1[:n], self.mean[:n], self.rstd[:n], self.h1[:n],
            [h[:n] for h in self.outs],
        )  # fmt: skip


def trunk_forward(trunk: Trunk, x: torch.Tensor, layout: Layout) -> TrunkCache:
    """Dense -> LayerNorm -> tanh -> (Dense -> leaky ReLU)*, keeping what backward needs."""
    z1 = x.mm(trunk.first_w.t()) + trunk.first_b
    n, mean, rstd = aten.native_layer_norm(
        z1, [z1.shape[-1]], trunk.norm_w, trunk.norm_b, layout.norm_eps
    )
    h = torch.tanh(n)
    h1, outs = h, []
    for w, b in trunk.hidden:
        h = nn.functional.leaky_relu(h.mm(w.t()) + b, layout.slope)
        outs.append(h)
    return TrunkCache(x, z1, mean, rstd, h1, outs)


def trunk_backward(
    trunk: Trunk, cache: TrunkCache, grad_out: torch.Tensor, layout: Layout, split: int | None
) -> tuple[torch.Tensor | None, list[torch.Tensor]]:
    """(input gradient, parameter gradients in Trunk order) for the output gradient `grad_out`.

    `split=None`: every row's loss is the parameters' loss; no input gradient. `split=k`: the
    parameter gradients come from rows [:k] only and the input gradient is that of rows [k:]
    (a critic's (s, a) rows carry the critic loss, its (s, pi(s)) rows the actor loss)."""
    k = split if split is not None else len(grad_out)
    dh, grads = grad_out, []
    inputs = [cache.h1, *cache.outs[:-1]]
    for (w, _), out, h_in in zip(
        reversed(trunk.hidden), reversed(cache.outs), reversed(inputs), strict=True
    ):
        dz = aten.leaky_relu_backward(dh, out, layout.slope, True)  # from the output: slope > 0
        grads += [dz[:k].sum(0), dz[:k].t().mm(h_in[:k])]  # reversed below: (weight, bias)
        dh = dz.mm(w)
    dn = aten.tanh_backward(dh, cache.h1)
    shape = [dn.shape[-1]]
    if split is None:
        dz1, d_norm_w, d_norm_b = aten.native_layer_norm_backward(
            dn, cache.z1, shape, cache.mean, cache.rstd, trunk.norm_w, trunk.norm_b,
            [True, True, True],
        )  # fmt: skip
    else:
        dz1 = aten.native_layer_norm_backward(
            dn, cache.z1, shape, cache.mean, cache.rstd, trunk.norm_w, trunk.norm_b,
            [True, False, False],
        )[0]  # fmt: skip
        x_hat = (cache.z1[:k] - cache.mean[:k]) * cache.rstd[:k]
        d_norm_w, d_norm_b = (dn[:k] * x_hat).sum(0), dn[:k].sum(0)
    grads += [d_norm_b, d_norm_w, dz1[:k].sum(0), dz1[:k].t().mm(cache.x[:k])]
    grads.reverse()
    dx = dz1[k:].mm(trunk.first_w) if split is not None else None
    return dx, grads


def _head_slice(w: torch.Tensor, b: torch.Tensor, single: torch.Tensor, width: int):
    """The single head's (weight, bias): rows [t * width, (t + 1) * width) of the layer."""
    weight = w.view(-1, width, w.shape[1]).index_select(0, single)[0]
    bias = b.view(-1, width).index_select(0, single)[0]
    return weight, bias


def head_forward(
    w: torch.Tensor, b: torch.Tensor, h: torch.Tensor, heads: Heads, width: int
) -> torch.Tensor:
    """Each row's `width` outputs of its task's head."""
    if heads.single is not None:
        weight, bias = _head_slice(w, b, heads.single, width)
        if width == 1:  # a row reduction, which fuses into the layer before; not a 1-wide GEMM
            return (h * weight[0]).sum(-1, keepdim=True) + bias
        return weight.mm(h.t()).t() + bias  # (W h^T)^T: ~1.5x faster than h W^T when this narrow
    out = torch.addmm(b, h, w.t())
    rows = torch.arange(len(h), device=h.device)
    return out.view(len(h), -1, width)[rows, heads.task]


def head_backward(
    w: torch.Tensor, h: torch.Tensor, heads: Heads, grad_sel: torch.Tensor, k: int
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """(d h for every row, [d weight, d bias] from rows [:k]) for `head_forward`'s output
    gradient `grad_sel`."""
    n, width = grad_sel.shape
    if heads.single is not None:
        weight = w.view(-1, width, h.shape[1]).index_select(0, heads.single)[0]
        if width == 1:  # outer product and row sum: elementwise work that fuses, not GEMMs
            dh = grad_sel * weight[0]
            head_w = (grad_sel[:k] * h[:k]).sum(0, keepdim=True)
        else:
            dh = grad_sel.mm(weight)
            head_w = grad_sel[:k].t().mm(h[:k])
        d_weight = torch.zeros_like(w).view(-1, width, h.shape[1])
        d_weight.index_copy_(0, heads.single, head_w.unsqueeze(0))
        d_bias = torch.zeros(w.shape[0] // width, width, dtype=w.dtype, device=w.device)
        d_bias.index_copy_(0, heads.single, grad_sel[:k].sum(0).unsqueeze(0))
        return dh, [d_weight.view_as(w), d_bias.view(-1)]
    grad_out = h.new_zeros(n, w.shape[0] // width, width)
    grad_out[torch.arange(n, device=h.device), heads.task] = grad_sel
    grad_out = grad_out.view(n, -1)
    return grad_out.mm(w), [grad_out[:k].t().mm(h[:k]), grad_out[:k].sum(0)]


def critic_forward(critic: Critic, x: torch.Tensor, heads: Heads, layout: Layout):
    """(Q of every row of x = [obs, action], the trunk's cache)."""
    cache = trunk_forward(critic.trunk, x, layout)
    return head_forward(critic.head_w, critic.head_b, cache.outs[-1], heads, 1)[:, 0], cache


def target_value(critic: Critic, x_t: torch.Tensor, heads: Heads, layout: Layout) -> torch.Tensor:
    """Q of every column of x_t = [obs, action] transposed, forward only (a target critic).

    Feature-major (activations as features x rows) makes every layer a W @ h GEMM with neither
    operand transposed, ~10% faster at 128 rows than batch-major's h @ W^T; only the target
    critics can use it, as nothing differentiates through them."""
    t, eps = critic.trunk, layout.norm_eps
    z = t.first_w.mm(x_t) + t.first_b[:, None]
    centred = z - z.mean(0, keepdim=True)
    rstd = torch.rsqrt(centred.square().mean(0, keepdim=True) + eps)
    h = torch.tanh(centred * rstd * t.norm_w[:, None] + t.norm_b[:, None])
    for w, b in t.hidden:
        h = nn.functional.leaky_relu(w.mm(h) + b[:, None], layout.slope)
    if heads.single is not None:
        weight, bias = _head_slice(critic.head_w, critic.head_b, heads.single, 1)
        return (h * weight[0][:, None]).sum(0) + bias
    out = critic.head_w.mm(h) + critic.head_b[:, None]  # heads x rows
    return out[heads.task, torch.arange(h.shape[1], device=h.device)]


def critic_backward(critic: Critic, cache, heads: Heads, grad_q, layout: Layout, split: int):
    """(input gradient of rows [split:], parameter gradients from rows [:split])."""
    dh, head_grads = head_backward(
        critic.head_w, cache.outs[-1], heads, grad_q.unsqueeze(-1), split
    )
    dx, trunk_grads = trunk_backward(critic.trunk, cache, dh, layout, split)
    return dx, trunk_grads + head_grads


def _joint_head(actor: Actor, a: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The mu and log-std layers as one layer whose task t owns rows [2at, 2a(t + 1)): mu's a
    rows, then log std's. One GEMM per pass instead of two."""
    hidden = actor.mu_w.shape[1]
    w = torch.cat([actor.mu_w.view(-1, a, hidden), actor.log_std_w.view(-1, a, hidden)], 1)
    b = torch.cat([actor.mu_b.view(-1, a), actor.log_std_b.view(-1, a)], 1)
    return w.view(-1, hidden), b.view(-1)


def actor_forward(actor: Actor, obs: torch.Tensor, heads: Heads, layout: Layout):
    """(mu, raw log std, clamped log std, the trunk's cache) of every row."""
    cache = trunk_forward(actor.trunk, obs, layout)
    a = layout.action_dim
    out = head_forward(*_joint_head(actor, a), cache.outs[-1], heads, 2 * a)
    mu, raw_log_std = out[:, :a], out[:, a:]
    log_std = raw_log_std.clamp(layout.log_std_min, layout.log_std_max)
    return mu, raw_log_std, log_std, cache


def actor_backward(actor: Actor, cache, heads: Heads, d_mu, d_log_std, layout: Layout):
    """The actor's parameter gradients (in `parameters()` order) for the given output gradients
    of the cache's rows."""
    h, k, a = cache.outs[-1], len(d_mu), layout.action_dim
    w, _ = _joint_head(actor, a)
    dh, (d_w, d_b) = head_backward(w, h, heads, torch.cat([d_mu, d_log_std], -1), k)
    _, trunk_grads = trunk_backward(actor.trunk, cache, dh, layout, None)
    d_w, d_b = d_w.view(-1, 2 * a, h.shape[1]), d_b.view(-1, 2 * a)
    head_grads = [
        d_w[:, :a].reshape(actor.mu_w.shape), d_b[:, :a].reshape(actor.mu_b.shape),
        d_w[:, a:].reshape(actor.log_std_w.shape), d_b[:, a:].reshape(actor.log_std_b.shape),
    ]  # fmt: skip
    return trunk_grads + head_grads


def _squashed_sample(mu, log_std, noise):
    """tanh(u), its log-prob (as MultiHeadActor.sample) and the std, for u = mu + std * noise."""
    std = log_std.exp()
    u = mu + std * noise
    gauss = (-0.5 * noise.square() - log_std - LOG_SQRT_2PI).sum(-1)
    squash = (2.0 * (LOG_2 - u - nn.functional.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), gauss - squash, std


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
    finite: torch.Tensor  # all three losses finite (a bool tensor)


class SacInputs(NamedTuple):
    """Everything one update reads, as tensors (the compiled function's arguments)."""

    actor: list[torch.Tensor]
    critic1: list[torch.Tensor]
    critic2: list[torch.Tensor]
    target1: list[torch.Tensor]
    target2: list[torch.Tensor]
    log_alpha: torch.Tensor
    batch: Batch
    single_head: torch.Tensor | None
    next_noise: torch.Tensor  # unit Gaussian draws for the next-state actions
    noise: torch.Tensor  # ... and for the current actions


def sac_inputs(sac, batch, next_noise: torch.Tensor, noise: torch.Tensor) -> SacInputs:
    return SacInputs(
        sac.actor_params, sac.critic1_params, sac.critic2_params, sac.target1_params,
        sac.target2_params, sac.log_alpha, batch, Heads.single_head(batch.task), next_noise, noise,
    )  # fmt: skip


@torch.no_grad()
def sac_gradients_of(layout: Layout, inp: SacInputs) -> Gradients:
    """The three SAC losses and their gradients (the maths of SAC.sac_losses)."""
    b = inp.batch
    n = len(b.obs)
    heads = Heads(b.task, inp.single_head)
    actor = actor_of(inp.actor, layout)
    critics = [critic_of(inp.critic1, layout), critic_of(inp.critic2, layout)]
    alpha = inp.log_alpha[b.task].exp()

    # The actor on [obs; next_obs]: the next actions for the target, the current for the loss.
    mu, raw_log_std, log_std, actor_cache = actor_forward(
        actor, torch.cat([b.obs, b.next_obs]), heads.twice(), layout
    )
    next_action, next_logp, _ = _squashed_sample(mu[n:], log_std[n:], inp.next_noise)
    action, logp, std = _squashed_sample(mu[:n], log_std[:n], inp.noise)
    raw_log_std = raw_log_std[:n]

    # Bellman target: min of the two target critics.
    x_next_t = torch.cat([b.next_obs.t(), next_action.t()])  # features x rows
    q_next = torch.min(
        target_value(critic_of(inp.target1, layout), x_next_t, heads, layout),
        target_value(critic_of(inp.target2, layout), x_next_t, heads, layout),
    )
    backup = b.reward + layout.gamma * (1.0 - b.done) * (q_next - alpha * next_logp)

    # Each critic on [(s, a); (s, pi(s))]: the critic loss from the first half, the actor's
    # mean(alpha logp - min Q(s, pi(s))) from the second.
    x = torch.cat([torch.cat([b.obs, b.action], -1), torch.cat([b.obs, action], -1)])
    (q1, cache1), (q2, cache2) = (critic_forward(c, x, heads.twice(), layout) for c in critics)
    err1, err2 = q1[:n] - backup, q2[:n] - backup
    critic_loss = err1.square().mean() + err2.square().mean()
    actor_loss = (alpha * logp - torch.min(q1[n:], q2[n:])).mean()
    first = q1[n:] <= q2[n:]  # torch.min's gradient goes to the first argument on ties
    d_min = torch.full_like(err1, -1.0 / n)
    zero = torch.zeros_like(d_min)
    d_in1, critic1_grads = critic_backward(
        critics[0], cache1, heads.twice(),
        torch.cat([err1 * (2.0 / n), torch.where(first, d_min, zero)]), layout, n,
    )  # fmt: skip
    d_in2, critic2_grads = critic_backward(
        critics[1], cache2, heads.twice(),
        torch.cat([err2 * (2.0 / n), torch.where(first, zero, d_min)]), layout, n,
    )  # fmt: skip

    d_action = (d_in1 + d_in2)[:, layout.obs_dim :]
    d_logp = (alpha / n).unsqueeze(-1)
    # d logp / du = 2 tanh(u) (the squash correction); d tanh(u) / du = 1 - tanh(u)^2.
    d_u = d_action * (1.0 - action.square()) + d_logp * 2.0 * action
    in_range = (raw_log_std >= layout.log_std_min) & (raw_log_std <= layout.log_std_max)
    d_log_std = (d_u * std * inp.noise - d_logp) * in_range
    actor_grads = actor_backward(actor, actor_cache.rows(n), heads, d_u, d_log_std, layout)

    # Alpha loss: -mean(log_alpha[task] (logp + target entropy)).
    per_row = -(logp + layout.target_entropy) / n
    alpha_loss = (inp.log_alpha[b.task] * per_row).sum()
    d_log_alpha = torch.zeros_like(inp.log_alpha).index_add_(0, b.task, per_row)
    finite = torch.isfinite(critic_loss + actor_loss + alpha_loss)
    return Gradients(
        critic_loss, actor_loss, alpha_loss, actor_grads, critic1_grads, critic2_grads,
        d_log_alpha, finite,
    )  # fmt: skip


def sac_gradients(sac, batch, next_noise: torch.Tensor, noise: torch.Tensor) -> Gradients:
    """`sac_gradients_of` for a SAC and a batch, uncompiled."""
    return sac_gradients_of(sac.layout, sac_inputs(sac, batch, next_noise, noise))


@torch.no_grad()
def kl_gradients_of(
    layout: Layout, actor_params: list[torch.Tensor], term: KlTerm, single_head: torch.Tensor | None
) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """`term.loss(actor)` (a KlTerm) and its gradient for every actor parameter, by hand."""
    n = len(term.obs)
    heads = Heads(term.task, single_head)
    actor = actor_of(actor_params, layout)
    mu_new, raw_log_std, log_std_new, cache = actor_forward(actor, term.obs, heads, layout)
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
    in_range = (raw_log_std >= layout.log_std_min) & (raw_log_std <= layout.log_std_max)
    grads = actor_backward(actor, cache, heads, d_mu * scale, d_log_std * scale * in_range, layout)
    return term.weight * kl.sum(-1).mean(), grads


def kl_gradients(sac, term: KlTerm) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """`kl_gradients_of` for a SAC's actor, uncompiled."""
    return kl_gradients_of(sac.layout, sac.actor_params, term, Heads.single_head(term.task))


_COMPILED: dict[str, object] = {}


def keep_compile_cache() -> str:
    """Where torch.compile keeps what it built: $TORCHINDUCTOR_CACHE_DIR if set, else
    $XDG_CACHE_HOME/ecd/torchinductor (~/.cache/ecd/torchinductor), which outlives the /tmp
    that inductor would use: the ~20 s first compilation is paid once per machine, not once
    per boot."""
    if not os.environ.get("TORCHINDUCTOR_CACHE_DIR"):
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        os.environ["TORCHINDUCTOR_CACHE_DIR"] = os.path.join(base, "ecd", "torchinductor")
    return os.environ["TORCHINDUCTOR_CACHE_DIR"]


def _compiled(name: str, fn):
    """`fn` compiled once per process (graphs are shared by every SAC of the same architecture
    and batch shape: parameters are graph inputs, not constants)."""
    if name not in _COMPILED:
        keep_compile_cache()
        _COMPILED[name] = torch.compile(fn, fullgraph=True, dynamic=False, options=COMPILE_OPTIONS)
    return _COMPILED[name]


def compiled_sac_gradients(sac, batch, next_noise, noise) -> Gradients:
    """`sac_gradients`, compiled."""
    fn = _compiled("sac", sac_gradients_of)
    return fn(sac.layout, sac_inputs(sac, batch, next_noise, noise))


def compiled_kl_gradients(sac, term: KlTerm) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """`kl_gradients`, compiled."""
    fn = _compiled("kl", kl_gradients_of)
    return fn(sac.layout, sac.actor_params, term, Heads.single_head(term.task))
