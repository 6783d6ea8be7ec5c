"""Distillation by unrolled training: two rules that train a network on the synthetic set and
differentiate through that training (where KRR, `experience.py`, solves the inner problem in
closed form).

The inner learner of both is behaviour cloning of one policy head: a network with the policy
trunk's architecture (Dense -> LayerNorm -> tanh, then Dense -> leaky ReLU, and a linear head)
regressing the centred actions from z-scored states by squared error, trained by plain SGD with
a learnable step size. Synthetic states and labels start as a random subset of the task's data
(or uniformly in its box, `init="random"`), are optimised by Adam, and stay inside the data's
box and the action range, as in `experience.py`.

- **`mtt`** (Matching Training Trajectories, Cazenavette et al., CVPR 2022). First `experts`
  networks are trained on the real data (minibatch SGD, `lr_teacher`), their parameters saved
  after every epoch: the expert trajectories. Each iteration picks an expert and a start epoch
  t < `max_start_epoch`, starts a student at the expert's theta*_t, takes `syn_steps` SGD steps
  on synthetic minibatches, and minimises ||theta_N - theta*_{t+M}||^2 / ||theta*_t -
  theta*_{t+M}||^2 with M = `expert_epochs`, backpropagating through the unrolled steps into
  the data and the step size.
- **`ofss`**. The ECD paper's description is all there is: it "updates the buffer with
  synthesized data using validation loss on real data, and replays it"; no public source was
  found. The rule implemented: each iteration trains an inner network for `inner_steps` SGD
  steps on synthetic minibatches and takes its squared error on a batch of the task's real data
  (the "validation loss on real data") as the loss of the synthetic set, backpropagated through
  those steps (Dataset Distillation's bilevel scheme, Wang et al. 2018, with real data as the
  outer objective). The inner network carries on from one iteration to the next and is
  re-initialised every `inner_reset_every` iterations (as Dataset Condensation trains its network
  between outer steps, Zhao et al. 2021), so the objective covers networks trained from 20 to
  300 steps: the horizon the held-out score trains for. A fresh network every iteration (1) sees
  only 20-step networks; measured on the proxy's demonstrations (`bench/ofss_horizon.py`), that
  objective falls while the held-out error rises, and the best-by-held-out rule then keeps the
  starting subset.

Both keep the set with the lowest held-out score: a fresh network trained on the synthetic set
for `eval_steps` steps, its error on held-out real rows (`val_mse`), the score `ofss` optimises
and the one the distillation-fidelity benchmark's action error measures.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from ecd_robot.distill import OFSS_RESET_EVERY
from ecd_robot.distill.experience import INITS, DistilledSet, SourceData, checked_source
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.rl.network_constants import CONTINUAL_WORLD_NETWORK

UNROLLED_RULES = ("mtt", "ofss")


@dataclass
class UnrolledConfig:
    """Settings of both rules; MTT's follow its CIFAR settings scaled to a task's ~2e4 rows."""

    rule: str = "mtt"
    size: int = 1000
    iterations: int = 200
    init: str = "subset"
    lr_data: float = 1e-2  # Adam on states (z-scored units) and labels, as experience.py
    width: int = 256  # the inner network: the policy trunk's architecture
    depth: int = 4
    leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"]
    layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"]
    lr_teacher: float = 1e-2  # SGD step of the experts, and the student's initial step size
    lr_lr: float = 1e-5  # SGD (momentum 0.5) on the learnable step size, as MTT
    syn_batch: int = 256  # synthetic rows per unrolled step
    # mtt
    experts: int = 5  # expert trajectories (CIFAR: 100)
    trajectory_epochs: int = 15  # epochs each expert trains, saved after each (CIFAR: 50)
    expert_batch: int = 256
    syn_steps: int = 20  # N: student steps on the synthetic set (CIFAR: 20)
    expert_epochs: int = 2  # M: expert epochs the N steps must match (CIFAR: 3)
    max_start_epoch: int = 10  # t is drawn below this (CIFAR: 20)
    # ofss
    inner_steps: int = 20  # training steps on the synthetic set per iteration
    # iterations one inner network trains through before a fresh one: 15 x 20 steps span the
    # held-out score's eval_steps (1: a fresh network each iteration, the rule before this field)
    inner_reset_every: int = OFSS_RESET_EVERY
    real_batch: int = 1024  # real rows of the outer (validation) loss per iteration
    # held-out score, both rules
    eval_steps: int = 300
    val_fraction: float = 0.05
    val_rows: int = 8192
    val_every: int = 50
    seed: int = 0

    def validate(self, n_source: int) -> None:
        if self.rule not in UNROLLED_RULES:
            raise UnknownNameError("unrolled distillation rule", self.rule, list(UNROLLED_RULES))
        if n_source == 0:
            raise ConfigError("cannot distill an empty buffer")
        if self.init not in INITS:
            raise ConfigError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")
        positive = (
            "size", "iterations", "width", "depth", "syn_batch", "experts", "trajectory_epochs",
            "expert_batch", "syn_steps", "expert_epochs", "max_start_epoch", "inner_steps",
            "inner_reset_every", "real_batch", "eval_steps", "val_every",
        )  # fmt: skip
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(
                    f"distillation {name} must be positive, got {getattr(self, name)}"
                )
        if self.max_start_epoch + self.expert_epochs > self.trajectory_epochs:
            raise ConfigError(
                f"mtt: a start epoch below {self.max_start_epoch} plus {self.expert_epochs} "
                f"expert epochs runs past the {self.trajectory_epochs} epochs recorded; lower "
                "max_start_epoch/expert_epochs or raise trajectory_epochs"
            )
        for name in ("lr_data", "lr_teacher", "lr_lr"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"distillation {name} must be > 0")
        n_train = n_source - max(1, int(n_source * self.val_fraction))
        if self.size > n_train:
            raise ConfigError(
                f"a memory of {self.size} cannot be distilled from {n_source} transitions "
                f"({n_train} after holding out validation data); use a smaller --size"
            )


# ----------------------------------------------------------------------------- the inner net
def init_params(cfg: UnrolledConfig, in_dim: int, out_dim: int, gen: torch.Generator):
    """A flat parameter list of the inner network: per layer (W, b), LayerNorm's (g, beta)
    after the first; Glorot-uniform kernels and zero biases (the policy's default init)."""
    dims = [in_dim] + [cfg.width] * cfg.depth + [out_dim]
    params = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(dims)):
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        params.append((torch.rand(fan_in, fan_out, generator=gen) * 2 - 1) * bound)
        params.append(torch.zeros(fan_out))
        if i == 0:
            params += [torch.ones(fan_out), torch.zeros(fan_out)]
    return params


def forward(cfg: UnrolledConfig, params: list[torch.Tensor], x: torch.Tensor) -> torch.Tensor:
    w, b, g, beta = params[:4]
    h = nn.functional.layer_norm(x @ w + b, (w.shape[1],), g, beta, cfg.layer_norm_eps).tanh()
    rest = params[4:]
    for i in range(0, len(rest) - 2, 2):
        h = nn.functional.leaky_relu(h @ rest[i] + rest[i + 1], cfg.leaky_slope)
    return h @ rest[-2] + rest[-1]


def mse(cfg: UnrolledConfig, params, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    return (forward(cfg, params, x) - y).square().sum(-1).mean()


def sgd_steps(cfg, params, x, y, steps: int, lr, gen: torch.Generator, differentiable: bool):
    """`steps` SGD steps on minibatches of (x, y); with `differentiable`, the returned
    parameters keep the graph back to x, y and lr (the unrolled training)."""
    # A start without a graph (an expert's checkpoint, a fresh init) becomes a leaf to
    # differentiate the first step's loss by.
    params = [
        p if differentiable and p.requires_grad else p.detach().requires_grad_(True) for p in params
    ]
    for _ in range(steps):
        idx = torch.randint(0, len(x), (min(cfg.syn_batch, len(x)),), generator=gen)
        loss = mse(cfg, params, x[idx], y[idx])
        grads = torch.autograd.grad(loss, params, create_graph=differentiable)
        if differentiable:
            params = [p - lr * g for p, g in zip(params, grads, strict=True)]
        else:
            with torch.no_grad():
                params = [
                    (p - lr * g).requires_grad_(True) for p, g in zip(params, grads, strict=True)
                ]
    return params


# ----------------------------------------------------------------------------- mtt
def expert_trajectories(cfg: UnrolledConfig, src: SourceData, gen: torch.Generator):
    """Per expert, its flat parameters at epochs 0..trajectory_epochs (real-data SGD)."""
    x, y = src.train_x, src.train_y
    per_epoch = max(1, len(x) // cfg.expert_batch)
    trajectories = []
    for _ in range(cfg.experts):
        params = [p.requires_grad_(True) for p in init_params(cfg, x.shape[1], y.shape[1], gen)]
        saved = [torch.cat([p.detach().reshape(-1) for p in params])]
        for _ in range(cfg.trajectory_epochs):
            order = torch.randperm(len(x), generator=gen)
            for k in range(per_epoch):
                idx = order[k * cfg.expert_batch : (k + 1) * cfg.expert_batch]
                grads = torch.autograd.grad(mse(cfg, params, x[idx], y[idx]), params)
                with torch.no_grad():
                    for p, g in zip(params, grads, strict=True):
                        p -= cfg.lr_teacher * g
            saved.append(torch.cat([p.detach().reshape(-1) for p in params]))
        trajectories.append(torch.stack(saved))
    return trajectories


def unflatten(flat: torch.Tensor, like: list[torch.Tensor]) -> list[torch.Tensor]:
    out, offset = [], 0
    for p in like:
        out.append(flat[offset : offset + p.numel()].view_as(p))
        offset += p.numel()
    return out


def held_out_mse(cfg: UnrolledConfig, src: SourceData, s_d, a_d, seed: int) -> float:
    """A fresh network trained on the synthetic set for `eval_steps` steps: its squared error
    on the held-out real rows (fixed init and batches per seed: comparable across iterations)."""
    gen = torch.Generator().manual_seed(seed)
    params = init_params(cfg, s_d.shape[1], a_d.shape[1], gen)
    params = sgd_steps(cfg, params, s_d.detach(), a_d.detach(), cfg.eval_steps,
                       cfg.lr_teacher, gen, differentiable=False)  # fmt: skip
    with torch.no_grad():
        return float(mse(cfg, params, src.val_x, src.val_y))


def distill_unrolled(obs: np.ndarray, labels: np.ndarray, cfg: UnrolledConfig) -> DistilledSet:
    """Distill (obs, labels) into `cfg.size` pairs by `cfg.rule` (module docstring)."""
    obs, labels = checked_source(obs, labels)
    cfg.validate(len(obs))
    started = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    src = SourceData(obs, labels, cfg.val_fraction, cfg.val_rows, rng)
    s_init, a_init = src.initial_set(cfg.init, cfg.size, rng, gen)
    s_d = s_init.clone().requires_grad_(True)
    a_d = a_init.clone().requires_grad_(True)
    lr = torch.tensor(cfg.lr_teacher, requires_grad=True)
    data_opt = torch.optim.Adam([s_d, a_d], lr=cfg.lr_data)
    lr_opt = torch.optim.SGD([lr], lr=cfg.lr_lr, momentum=0.5)
    experts = expert_trajectories(cfg, src, gen) if cfg.rule == "mtt" else []
    shapes = init_params(cfg, obs.shape[1], labels.shape[1], torch.Generator().manual_seed(0))
    eval_seed = cfg.seed + 7919

    initial = {"val_mse": held_out_mse(cfg, src, s_d, a_d, eval_seed)}
    best = {"iteration": 0, **initial, "s": s_d.detach().clone(), "a": a_d.detach().clone()}
    curve = [{"iteration": 0, **initial}]
    for iteration in range(1, cfg.iterations + 1):
        if cfg.rule == "mtt":
            trajectory = experts[int(torch.randint(cfg.experts, (1,), generator=gen))]
            t = int(torch.randint(cfg.max_start_epoch, (1,), generator=gen))
            start, target = trajectory[t], trajectory[t + cfg.expert_epochs]
            student = sgd_steps(cfg, unflatten(start, shapes), s_d, a_d, cfg.syn_steps, lr, gen,
                                differentiable=True)  # fmt: skip
            end = torch.cat([p.reshape(-1) for p in student])
            loss = (end - target).square().sum() / (start - target).square().sum()
        else:
            if (iteration - 1) % cfg.inner_reset_every == 0:
                inner = init_params(cfg, obs.shape[1], labels.shape[1], gen)
            trained = sgd_steps(cfg, inner, s_d, a_d, cfg.inner_steps, lr, gen, differentiable=True)
            x_r, y_r = src.batch(rng, cfg.real_batch)
            loss = mse(cfg, trained, x_r, y_r)
            inner = [p.detach() for p in trained]  # goes on training from here next iteration
        if not torch.isfinite(loss):
            raise ConfigError(f"{cfg.rule} distillation loss became non-finite at {iteration}")
        data_opt.zero_grad(set_to_none=True)
        lr_opt.zero_grad(set_to_none=True)
        loss.backward()
        s_d.grad[:, src.frozen] = 0.0
        data_opt.step()
        lr_opt.step()
        with torch.no_grad():
            src.clamp(s_d, a_d)
            lr.clamp_(min=1e-6)  # a negative step size would train away from the data
        if iteration % cfg.val_every == 0 or iteration == cfg.iterations:
            score = held_out_mse(cfg, src, s_d, a_d, eval_seed)
            curve.append({"iteration": iteration, "loss": float(loss.detach()), "val_mse": score,
                          "lr": float(lr.detach())})  # fmt: skip
            if score < best["val_mse"]:
                best = {"iteration": iteration, "val_mse": score}
                best.update(s=s_d.detach().clone(), a=a_d.detach().clone())

    final_obs, final_action = src.to_original(best["s"], best["a"])
    log = {
        "config": asdict(cfg),
        "source_size": len(obs),
        "initial": initial,
        "final": {"val_mse": best["val_mse"]},
        "best_iteration": best["iteration"],
        "curve": curve,
        "seconds": round(time.perf_counter() - started, 2),
    }
    return DistilledSet(final_obs.numpy(), final_action.numpy(), log)
