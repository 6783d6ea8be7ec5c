"""Continual World networks: a 4x256 trunk (LayerNorm + tanh first, leaky ReLU after) and
multi-head outputs, one head per task position. The task index selects a head; it is never an
input to the trunk (Continual World's `hide_task_id`).

Continual World builds them in Keras (`continualworld/sac/models.py`): `tf.nn.leaky_relu`
(slope 0.2), `LayerNormalization` (epsilon 1e-3), Dense layers with Glorot-uniform kernels and
zero biases. Those are the defaults here (`network_constants.py`). torch's own defaults (slope
0.01, epsilon 1e-5, its Kaiming-uniform init) are `LEGACY_NETWORK`: what every checkpoint saved
before these fields existed was built with, and what reading such a checkpoint rebuilds."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from ecd_robot.rl.network_constants import CONTINUAL_WORLD_NETWORK, INITS

LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)
LOG_2 = math.log(2.0)


@dataclass(frozen=True)
class NetworkSpec:
    """Everything needed to rebuild an actor or critic: saved in every policy checkpoint."""

    obs_dim: int
    action_dim: int
    num_tasks: int
    hidden_size: int = 256
    hidden_layers: int = 4
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"]
    layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"]
    init: str = CONTINUAL_WORLD_NETWORK["init"]  # or "torch": the layers' own initialisation
    # A fixed affine map the actor applies to its input, (obs - obs_shift) * obs_scale, per
    # dimension; None is the identity (SAC, as Continual World). The bc learner uses
    # `workspace_normalisation`. Part of the spec, so every checkpoint rebuilds it.
    obs_shift: tuple[float, ...] | None = None
    obs_scale: tuple[float, ...] | None = None
    # PackNet (continual/packnet.py): every trunk kernel weight has an owner task, kept in the
    # network's state dict, and task k's rows see only the weights that tasks <= k own.
    weight_owners: bool = False

    def __post_init__(self) -> None:
        if self.init not in INITS:
            raise ValueError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")
        for name in ("obs_shift", "obs_scale"):  # JSON gives lists; keep the spec hashable
            value = getattr(self, name)
            if value is not None:
                if len(value) != self.obs_dim:
                    raise ValueError(f"{name} has {len(value)} entries for {self.obs_dim}-D obs")
                object.__setattr__(self, name, tuple(float(v) for v in value))


# The Meta-World table region the 12-D layout's positions (hand, two objects, goal) lie in:
# centred on it and in decimetres, cm-scale differences reach the first layer at O(0.1) instead
# of O(0.01) against its biases; behaviour cloning's error fell 1.8x at 3000 steps (faucet-close).
WORKSPACE_CENTRE_M = (0.0, 0.6, 0.15)
WORKSPACE_SCALE_PER_M = 10.0


def workspace_normalisation(obs_layout: str) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
    """(shift, scale) for the 12-D layout; None (identity) for any other."""
    if obs_layout != "cw12":
        return None
    return WORKSPACE_CENTRE_M * 4, (WORKSPACE_SCALE_PER_M,) * 12


def make_trunk(in_dim: int, spec: NetworkSpec) -> nn.Sequential:
    """Dense -> LayerNorm -> tanh, then (Dense -> leaky ReLU) for the remaining layers."""
    width = spec.hidden_size
    layers: list[nn.Module] = [
        nn.Linear(in_dim, width), nn.LayerNorm(width, eps=spec.layer_norm_eps), nn.Tanh()
    ]  # fmt: skip
    for _ in range(spec.hidden_layers - 1):
        layers += [nn.Linear(width, width), nn.LeakyReLU(spec.leaky_slope)]
    return nn.Sequential(*layers)


def initialise(module: nn.Module, init: str) -> None:
    """Glorot-uniform kernels and zero biases for every Dense layer of `module` ("glorot", as
    Keras builds Continual World's); "torch" keeps the layers' own initialisation."""
    if init == "torch":
        return
    for layer in module.modules():
        if isinstance(layer, nn.Linear):
            nn.init.xavier_uniform_(layer.weight)
            nn.init.zeros_(layer.bias)


FREE_OWNER = 255  # a weight no task owns (pruned, zero): seen by no task
MAX_OWNED_TASKS = FREE_OWNER  # owners are uint8 task indices below the free mark


def register_owners(module: nn.Module, trunk: nn.Sequential) -> list[str]:
    """One uint8 owner buffer per Linear kernel of `trunk`, all owned by task 0 at the start;
    returns their names, in layer order."""
    names = []
    for i, layer in enumerate(trunk):
        if isinstance(layer, nn.Linear):
            name = f"owner_{i}"
            module.register_buffer(name, torch.zeros(layer.weight.shape, dtype=torch.uint8))
            names.append(name)
    return names


def run_trunk(module: nn.Module, trunk: nn.Sequential, x: torch.Tensor, task) -> torch.Tensor:
    """`trunk(x)`, where `module` has owner buffers: each row through the kernels masked to
    the weights its task may see (owner <= task), one pass per task present in the batch."""
    owners: list[str] = module.owner_names
    if not owners:
        return trunk(x)
    if task is None:
        raise ValueError("a network with per-task weight owners needs the rows' task indices")
    tasks = torch.unique(task)
    if len(tasks) == 1:
        return _masked_pass(module, trunk, x, int(tasks[0]))
    out = torch.empty(x.shape[0], module.spec.hidden_size, dtype=x.dtype, device=x.device)
    for t in tasks.tolist():
        rows = task == t
        out[rows] = _masked_pass(module, trunk, x[rows], t)
    return out


def _masked_pass(module: nn.Module, trunk: nn.Sequential, x: torch.Tensor, task: int):
    for i, layer in enumerate(trunk):
        if isinstance(layer, nn.Linear):
            seen = getattr(module, f"owner_{i}") <= task
            x = nn.functional.linear(x, layer.weight * seen, layer.bias)
        else:
            x = layer(x)
    return x


def select_heads(out: torch.Tensor, task: torch.Tensor, width: int) -> torch.Tensor:
    """Pick, for each row, the `width` outputs of that row's task head from all heads."""
    rows = torch.arange(out.shape[0], device=out.device)
    return out.view(out.shape[0], -1, width)[rows, task]


class MultiHeadActor(nn.Module):
    """Tanh-squashed Gaussian policy with a (mu, log sigma) head pair per task."""

    def __init__(self, spec: NetworkSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trunk = make_trunk(spec.obs_dim, spec)
        self.mu = nn.Linear(spec.hidden_size, spec.action_dim * spec.num_tasks)
        self.log_std = nn.Linear(spec.hidden_size, spec.action_dim * spec.num_tasks)
        initialise(self, spec.init)
        self.owner_names = register_owners(self, self.trunk) if spec.weight_owners else []
        self.normalises = spec.obs_shift is not None
        if self.normalises:
            # Not persistent: the spec carries the values, so state dicts stay the same keys.
            shift, scale = torch.tensor(spec.obs_shift), torch.tensor(spec.obs_scale)
            self.register_buffer("obs_shift", shift, persistent=False)
            self.register_buffer("obs_scale", scale, persistent=False)

    def features(self, obs: torch.Tensor, task: torch.Tensor | None = None) -> torch.Tensor:
        """The trunk's output (shared by every head) for raw observations; `task` is needed
        only by a network with weight owners (PackNet), whose trunk differs per task."""
        if self.normalises:
            obs = (obs - self.obs_shift) * self.obs_scale
        return run_trunk(self, self.trunk, obs, task)

    def forward(self, obs: torch.Tensor, task: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Pre-tanh Gaussian parameters (mu, log sigma) of each row's task head."""
        h = self.features(obs, task)
        a = self.spec.action_dim
        mu = select_heads(self.mu(h), task, a)
        log_std = select_heads(self.log_std(h), task, a)
        return mu, log_std.clamp(self.spec.log_std_min, self.spec.log_std_max)

    def sample(
        self,
        obs: torch.Tensor,
        task: torch.Tensor,
        deterministic: bool = False,
        generator: torch.Generator | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A squashed action in [-1, 1] and its log-probability (tanh correction included)."""
        mu, log_std = self(obs, task)
        if deterministic:
            u = mu
            noise = torch.zeros_like(mu)
        else:
            noise = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
            u = mu + log_std.exp() * noise
        # log N(u; mu, sigma) = -eps^2/2 - log sigma - log sqrt(2 pi), with eps the unit noise;
        # minus log |d tanh(u)/du| = 2 (log 2 - u - softplus(-2u)), numerically stable.
        gauss = (-0.5 * noise.square() - log_std - LOG_SQRT_2PI).sum(-1)
        squash = (2.0 * (LOG_2 - u - nn.functional.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), gauss - squash


class MultiHeadCritic(nn.Module):
    """Q(s, a) with one output per task head."""

    def __init__(self, spec: NetworkSpec) -> None:
        super().__init__()
        self.spec = spec
        self.trunk = make_trunk(spec.obs_dim + spec.action_dim, spec)
        self.head = nn.Linear(spec.hidden_size, spec.num_tasks)
        initialise(self, spec.init)
        self.owner_names = register_owners(self, self.trunk) if spec.weight_owners else []

    def forward(self, obs: torch.Tensor, action: torch.Tensor, task: torch.Tensor) -> torch.Tensor:
        out = self.head(run_trunk(self, self.trunk, torch.cat([obs, action], dim=-1), task))
        return select_heads(out, task, 1).squeeze(-1)
