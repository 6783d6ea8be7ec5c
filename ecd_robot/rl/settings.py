"""The SAC learner's settings: what `rl/` reads, defined here so nothing in `rl/` imports the
application config. `TrainConfig.sac` is this dataclass: its field names are the YAML keys and
the `ecd train` flags, so they stay as they are.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from ecd_robot.errors import ConfigError
from ecd_robot.rl.network_constants import CONTINUAL_WORLD_NETWORK

# How an update's gradients are computed (`SACConfig.update_backend`, rl/sac.py).
UPDATE_BACKENDS = ("auto", "autograd", "manual", "compiled")
# What "auto" picks when a run's method allows it (`continual.registry` falls back to autograd
# for the methods that need it); this environment variable picks another.
AUTO_BACKEND_ENV = "ECD_UPDATE_BACKEND"


def auto_update_backend() -> str:
    """The backend "auto" means on this machine: $ECD_UPDATE_BACKEND, else "compiled" (which
    itself falls back to "manual", with a warning, where no compiler works)."""
    chosen = os.environ.get(AUTO_BACKEND_ENV, "compiled")
    if chosen not in UPDATE_BACKENDS or chosen == "auto":
        raise ConfigError(
            f"${AUTO_BACKEND_ENV} must be one of autograd, manual, compiled; got {chosen!r}"
        )
    return chosen


# Continual World's target entropy: act_dim * log(sigma_target * sqrt(2*pi*e)), sigma_target=0.089.
CW_TARGET_SIGMA = 0.089


def cw_target_entropy(action_dim: int) -> float:
    """Continual World's per-task SAC target entropy (about -4 for the 4-D Meta-World action)."""
    return action_dim * math.log(CW_TARGET_SIGMA * math.sqrt(2 * math.pi * math.e))


@dataclass
class SACConfig:
    """SAC with Continual World's settings (reference note §2) as defaults."""

    hidden_size: int = 256  # width of each of the 4 trunk layers
    hidden_layers: int = 4
    lr: float = 1e-3  # one learning rate for actor, critics and alpha (CW uses a single Adam)
    batch_size: int = 128
    gamma: float = 0.99
    polyak: float = 0.995
    init_log_alpha: float = 1.0  # CW initialises log alpha to 1 (alpha ~ 2.72)
    target_entropy: float | None = None  # None: Continual World's value, about -4
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    # Continual World's network constants (rl/network_constants.py): leaky ReLU slope 0.2,
    # LayerNorm epsilon 1e-3, Glorot-uniform kernels and zero biases ("glorot"). Runs recorded
    # before these fields had torch's (0.01, 1e-5, "torch"); `TrainConfig.from_record`.
    leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"]
    layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"]
    network_init: str = CONTINUAL_WORLD_NETWORK["init"]
    start_steps: int = 10_000  # uniform-random actions at the start of every task
    update_after: int = 1_000  # counted per task
    update_every: int = 50  # ... and then `update_every` gradient steps each time
    replay_size: int = 1_000_000
    reset_optimizer_on_task_change: bool = True
    reset_critic_on_task_change: bool = False
    # How an update's gradients are computed: autograd; "manual" (the same gradients written out,
    # ecd_robot/rl/manual_grad.py); "compiled" (manual, fused by torch.compile: ~1.5x the
    # updates/s of autograd on the 2-core CPU; ~20 s of compilation once per machine, ~3 s per
    # process after); or "auto": the fastest the run's method allows (`auto_update_backend`).
    update_backend: str = "auto"
