"""Experience distillation (paper Algorithm 1, Eqs. 1-5): a small synthetic set of (s, a) pairs
whose kernel-ridge regression reproduces the task's data, with a Frechet term that keeps the
synthetic states distributed like the original ones.

States are optimised in z-scored space and kept inside the source data's per-dimension box;
labels (the buffer's actions, centred) are optimised too. Every iteration draws fresh kernel
networks; early stopping uses held-out KRR error under fixed validation networks that never
drive the optimisation.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ecd_robot.distill import KRR_REDUCTIONS
from ecd_robot.distill.kernels import (
    draw_networks,
    frechet_distance,
    gaussian_stats,
    krr_loss,
    sqrtm_psd,
    stack_features,
)
from ecd_robot.errors import NPZ_DAMAGE, CheckpointError, ConfigError, UnknownNameError
from ecd_robot.outputs import replace_atomically
from ecd_robot.rl.network_constants import CONTINUAL_WORLD_NETWORK

INITS = ("random", "subset")


@dataclass
class DistillConfig:
    """Defaults follow the paper (size 1000, Frechet weight 1) and the reference spec (§7.1)."""

    size: int = 1000
    frechet_weight: float = 1.0
    iterations: int = 500
    networks: int = 4  # random kernel networks per iteration
    width: int = 256  # ... with the policy trunk's architecture
    depth: int = 4
    ridge: float = 1e-3  # lambda = ridge * tr(K_dd) / N_d
    kernel_bias: float = 0.01
    krr_batch: int = 2048  # original rows per iteration for the KRR term
    # Eq. 1 is half the *sum* over the original rows ("sum": each batch's mean times the rows
    # it estimates, so lambda of Eq. 5 weighs the Frechet term as the paper does); "mean" is
    # half the mean, what ecd used before (it made lambda count ~N times more).
    krr_reduction: str = "sum"
    # The kernel networks follow the policy trunk's constants (Continual World's by default).
    leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"]
    layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"]
    frechet_batch: int = 4096  # original rows per iteration for the Frechet statistics
    lr: float = 1e-2  # Adam on states (z-scored units) and labels, cosine decay to 0.1x
    init: str = "random"  # paper: uniform within the source bounds; or "subset"
    val_fraction: float = 0.05
    val_rows: int = 8192
    val_networks: int = 4
    val_every: int = 50
    patience: int = 300
    seed: int = 0

    def validate(self, n_source: int) -> None:
        if n_source == 0:
            raise ConfigError("cannot distill an empty buffer")
        if self.init not in INITS:
            raise ConfigError(f"init must be one of {', '.join(INITS)}, got {self.init!r}")
        for name in ("size", "iterations", "networks", "width", "depth", "val_every"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"distillation {name} must be positive")
        if self.frechet_weight < 0 or self.ridge <= 0:
            raise ConfigError("frechet_weight must be >= 0 and ridge > 0")
        if self.krr_reduction not in KRR_REDUCTIONS:
            raise UnknownNameError("KRR reduction", self.krr_reduction, list(KRR_REDUCTIONS))
        n_train = n_source - max(1, int(n_source * self.val_fraction))
        if self.size > n_train:
            raise ConfigError(
                f"a memory of {self.size} cannot be distilled from {n_source} transitions "
                f"({n_train} after holding out validation data); use a smaller --size"
            )


@dataclass
class DistilledSet:
    obs: np.ndarray  # (size, obs_dim), in the original units
    action: np.ndarray  # (size, action_dim) labels
    log: dict[str, Any] = field(default_factory=dict)

    def save(self, path: Path) -> None:
        """An npz of `obs`, `action` and a JSON `log` (loaded without pickle)."""
        log = np.str_(json.dumps(self.log))
        replace_atomically(
            path, lambda tmp: np.savez(tmp, obs=self.obs, action=self.action, log=log)
        )

    @staticmethod
    def load(path: Path) -> DistilledSet:
        try:
            with np.load(path, allow_pickle=False) as data:
                return DistilledSet(data["obs"], data["action"], json.loads(str(data["log"])))
        except NPZ_DAMAGE as exc:
            raise CheckpointError(f"distilled set {path} is missing or corrupt: {exc}") from exc


def checked_source(obs, labels) -> tuple[np.ndarray, np.ndarray]:
    """(obs, labels) as arrays, refused unless (N, d) and (N, k) rows of finite numbers."""
    obs, labels = np.asarray(obs), np.asarray(labels)
    if obs.ndim != 2 or labels.ndim != 2 or len(obs) != len(labels):
        raise ConfigError(f"expected obs (N, d) and labels (N, k); got {obs.shape}, {labels.shape}")
    if not (np.isfinite(obs).all() and np.isfinite(labels).all()):
        raise ConfigError("the source data contains NaN or inf")
    return obs, labels


class SourceData:
    """The original data, split into training and held-out rows, z-scored, as float32 tensors;
    the box (and action range) every synthetic set stays in."""

    def __init__(
        self, obs: np.ndarray, labels: np.ndarray, val_fraction: float, val_rows: int, rng
    ) -> None:
        n = len(obs)
        order = rng.permutation(n)
        n_val = max(1, int(n * val_fraction))
        val, train = order[:n_val][:val_rows], order[n_val:]
        x = torch.from_numpy(np.asarray(obs, dtype=np.float32))
        y = torch.from_numpy(np.asarray(labels, dtype=np.float32))
        self.mean = x[train].mean(0)
        std = x[train].std(0)
        self.frozen = std < 1e-6  # constant dimensions (e.g. zero padding) are not optimised
        self.std = std.clamp_min(1e-3)
        self.label_mean = y[train].mean(0)
        z = (x - self.mean) / self.std
        self.train_x, self.train_y = z[train], y[train] - self.label_mean
        self.val_x, self.val_y = z[val], y[val] - self.label_mean
        self.low, self.high = self.train_x.min(0).values, self.train_x.max(0).values
        self.label_low = -1.0 - self.label_mean  # labels are actions in [-1, 1]
        self.label_high = 1.0 - self.label_mean

    def batch(self, rng: np.random.Generator, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        idx = torch.from_numpy(rng.integers(0, len(self.train_x), size=min(n, len(self.train_x))))
        return self.train_x[idx], self.train_y[idx]

    def initial_set(
        self, init: str, size: int, rng: np.random.Generator, gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The synthetic set's start: uniform in the box with random training labels (the
        paper's "random"), or a random subset of the training rows ("subset")."""
        if init == "random":
            u = torch.rand(size, self.train_x.shape[1], generator=gen)
            s_init = self.low + u * (self.high - self.low)
            a_init = self.train_y[torch.from_numpy(rng.integers(0, len(self.train_y), size))]
            return s_init, a_init
        pick = torch.from_numpy(rng.choice(len(self.train_x), size, replace=False))
        return self.train_x[pick], self.train_y[pick]

    def clamp(self, s: torch.Tensor, a: torch.Tensor) -> None:
        """In place: states inside the training data's box, labels valid actions."""
        s.copy_(torch.maximum(torch.minimum(s, self.high), self.low))
        a.copy_(torch.maximum(torch.minimum(a, self.label_high), self.label_low))

    def to_original(self, s: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A synthetic set back in the data's units."""
        return s * self.std + self.mean, a + self.label_mean


def _frechet_term(h_o: list[torch.Tensor], h_d: list[torch.Tensor]) -> torch.Tensor:
    """Eq. 4 per kernel network (p = width < N_d keeps S_d full rank), averaged.

    `h_o` are the networks' features of original rows (no gradient), `h_d` of the distilled set.
    """
    total = torch.zeros((), dtype=torch.float64)
    for feat_o, feat_d in zip(h_o, h_d, strict=True):
        with torch.no_grad():
            mean_o, cov_o = gaussian_stats(feat_o)
            cov_sqrt, trace = sqrtm_psd(cov_o), torch.trace(cov_o)
        total = total + frechet_distance(mean_o, cov_sqrt, trace, feat_d)
    return total / len(h_o)


def _evaluate(cfg: DistillConfig, nets, src: SourceData, s_d, a_d) -> dict[str, float]:
    """Held-out KRR error and Frechet distance under the fixed validation networks."""
    with torch.no_grad():
        h_d = [net(s_d) for net in nets]
        h_v = [net(src.val_x) for net in nets]
        phi_d, phi_v = stack_features(h_d, cfg.kernel_bias), stack_features(h_v, cfg.kernel_bias)
        krr = float(krr_loss(phi_d, a_d, phi_v, src.val_y, cfg.ridge))
        fd = float(_frechet_term(h_v, h_d)) if len(src.val_x) > 1 else float("nan")
    return {"val_krr": krr, "val_frechet": fd}


def distill_experience(
    obs: np.ndarray,
    labels: np.ndarray,
    cfg: DistillConfig,
    progress: Callable[[int, dict[str, float]], None] | None = None,
) -> DistilledSet:
    """Distill (obs, labels) into `cfg.size` synthetic pairs; see the module docstring."""
    obs, labels = checked_source(obs, labels)
    cfg.validate(len(obs))
    started = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    src = SourceData(obs, labels, cfg.val_fraction, cfg.val_rows, rng)
    dim = obs.shape[1]
    s_init, a_init = src.initial_set(cfg.init, cfg.size, rng, gen)
    s_d = s_init.clone().requires_grad_(True)
    a_d = a_init.clone().requires_grad_(True)
    optimizer = torch.optim.Adam([s_d, a_d], lr=cfg.lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda t: 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * t / cfg.iterations))
    )
    val_nets = draw_networks(
        cfg.val_networks, dim, cfg.width, cfg.depth, torch.Generator().manual_seed(cfg.seed + 7919),
        cfg.leaky_slope, cfg.layer_norm_eps,
    )  # fmt: skip
    # Eq. 1 over the whole source: each batch's per-row mean times the rows it stands for.
    krr_scale = len(src.train_x) if cfg.krr_reduction == "sum" else 1.0
    initial = _evaluate(cfg, val_nets, src, s_d.detach(), a_d.detach())
    best = {"iteration": 0, **initial, "s": s_d.detach().clone(), "a": a_d.detach().clone()}
    curve = [{"iteration": 0, **initial}]
    last_train: dict[str, float] = {}
    iteration = 0
    for iteration in range(1, cfg.iterations + 1):
        nets = draw_networks(
            cfg.networks, dim, cfg.width, cfg.depth, gen, cfg.leaky_slope, cfg.layer_norm_eps
        )
        # One source batch serves both terms: its first krr_batch rows for the regression, all
        # of it for the Frechet statistics (which want more rows than the regression).
        use_fd = cfg.frechet_weight > 0
        x_o, y_o = src.batch(
            rng, max(cfg.krr_batch, cfg.frechet_batch) if use_fd else cfg.krr_batch
        )
        with torch.no_grad():
            h_o = [net(x_o) for net in nets]
            phi_o = stack_features([h[: cfg.krr_batch] for h in h_o], cfg.kernel_bias)
        h_d = [net(s_d) for net in nets]
        phi_d = stack_features(h_d, cfg.kernel_bias)
        loss_krr = krr_loss(phi_d, a_d, phi_o, y_o[: cfg.krr_batch], cfg.ridge)  # per row
        loss = krr_scale * loss_krr
        loss_fd = torch.zeros((), dtype=torch.float64)
        if use_fd:
            loss_fd = _frechet_term(h_o, h_d)
            loss = loss + cfg.frechet_weight * loss_fd
        if not torch.isfinite(loss):
            raise ConfigError(f"distillation loss became non-finite at iteration {iteration}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        s_d.grad[:, src.frozen] = 0.0
        optimizer.step()
        schedule.step()
        with torch.no_grad():  # stay inside the source data's box; labels stay valid actions
            src.clamp(s_d, a_d)
        last_train = {"krr": float(loss_krr.detach()), "frechet": float(loss_fd.detach())}
        if iteration % cfg.val_every == 0 or iteration == cfg.iterations:
            scores = _evaluate(cfg, val_nets, src, s_d.detach(), a_d.detach())
            curve.append({"iteration": iteration, **last_train, **scores})
            if progress is not None:
                progress(iteration, curve[-1])
            if scores["val_krr"] < best["val_krr"]:
                best = {"iteration": iteration, **scores}
                best.update(s=s_d.detach().clone(), a=a_d.detach().clone())
            elif iteration - best["iteration"] >= cfg.patience:
                break

    final_obs, final_action = src.to_original(best["s"], best["a"])
    log = {
        "config": asdict(cfg),
        "source_size": len(obs),
        "initial": initial,
        "final": {k: best[k] for k in ("val_krr", "val_frechet")},
        "best_iteration": best["iteration"],
        "iterations_run": iteration,
        "curve": curve,
        "seconds": round(time.perf_counter() - started, 2),
    }
    return DistilledSet(final_obs.numpy(), final_action.numpy(), log)


def load_source(path: Path, task_index: int | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """(obs, actions, description) from an expert dataset or a run's saved replay buffer.

    A buffer (`checkpoints/latest/buffer.npz`) can hold several tasks: `task_index` picks one
    (default: the last task in it).
    """
    if not Path(path).is_file():
        raise CheckpointError(f"source file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            files = set(data.files)
            if not {"obs", "action"} <= files:
                raise CheckpointError(f"{path} has no obs/action arrays: not a dataset or buffer")
            obs, action = data["obs"], data["action"]
            if "size" not in files:
                return obs, action, {"source": str(path)}
            size = int(data["size"])
            obs, action, task = obs[:size], action[:size], data["task"][:size]
    except NPZ_DAMAGE as exc:
        raise CheckpointError(f"source file {path} is corrupt: {exc}") from exc
    chosen = int(task.max()) if task_index is None and size else task_index
    keep = task == chosen
    if not keep.any():
        raise ConfigError(f"{path} holds no transitions of task index {chosen}")
    return obs[keep], action[keep], {"source": str(path), "task_index": chosen}
