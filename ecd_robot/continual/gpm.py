"""`gpm`: Gradient Projection Memory (Saha, Garg & Roy, ICLR 2021).

After each task, every kernel layer of the shared trunks keeps an orthonormal basis M of the
inputs it saw on `gpm_samples` of the task's states; later tasks change each layer only in the
directions orthogonal to it, so the layer's output on those inputs stays where it was.

- **The basis.** A layer's inputs on the task's states, R (one column per state), are taken
  with a constant 1 appended: W x + b = [W b][x; 1], so the bias is protected by the same
  projection. Task 0: the left singular vectors of R that explain a share `threshold` of its
  energy ||R||^2. Later tasks (Saha et al.'s Algorithm 1): R's part outside the current basis,
  R - M M^T R, is decomposed, and only as many of its singular vectors join M as the energy
  still missing needs, counted against the whole ||R||^2. The threshold is `gpm_threshold` +
  `gpm_threshold_step` per task, capped at 1 (their 0.97 + 0.003 t).
- **The projection.** The paper projects the gradient of SGD: g <- g - g M M^T. This project's
  learners step with Adam, which rescales every coordinate and so moves a projected gradient
  back into the old subspace; GPM here projects the *step*: after each optimiser step the
  change of each protected layer, [dW db], becomes [dW db] - [dW db] M M^T.
- **What is protected.** The actor's trunk, and the critics' under the sac learner. LayerNorm's
  scale and shift act on every input alike, which no input subspace can protect: they train in
  task 0 and are frozen after it. The heads are per task and not projected: an old head gets
  no gradient, and with Adam reset at each task (`sac.reset_optimizer_on_task_change`, the
  default) none of its momentum either, so it does not move.

It keeps no transitions (per-task buffer size 0); `memory_stats` reports the floats of the bases
(`basis_floats`, the run's total after each task) and the largest share of a layer's input
space they fill (`basis_fill`: at 1.0 that layer can no longer learn).
"""

from __future__ import annotations

import json

import numpy as np
import torch
from torch import nn

from ecd_robot.config import CLONING_LEARNERS, TrainConfig
from ecd_robot.continual.methods import ContinualMethod, TaskContext
from ecd_robot.errors import ConfigError
from ecd_robot.rl.sac import SAC


def _sac_of(learner) -> SAC:
    return getattr(learner, "sac", learner)


def layer_inputs(trunk: nn.Sequential, x: torch.Tensor) -> list[torch.Tensor]:
    """The input of every Linear layer of `trunk` on the rows of `x`, in layer order."""
    inputs = []
    for layer in trunk:
        if isinstance(layer, nn.Linear):
            inputs.append(x)
        x = layer(x)
    return inputs


def extend_basis(
    basis: torch.Tensor | None, inputs: torch.Tensor, threshold: float
) -> torch.Tensor:
    """Saha et al.'s basis update: `inputs` (rows = samples, features = columns) adds the
    fewest new directions to `basis` (features x k, orthonormal; None: empty) with which the
    basis explains a share `threshold` of the inputs' energy. float64 throughout."""
    r = inputs.double().T  # (features, samples)
    total = float(r.square().sum())
    if basis is None:
        basis = r.new_zeros((r.shape[0], 0))
    residual = r - basis @ (basis.T @ r)
    u, s, _ = torch.linalg.svd(residual, full_matrices=False)
    explained = total - float(residual.square().sum())
    # Energy still to explain, less a tolerance of 1e-12 of the whole: at threshold 1 the
    # numerically zero directions of a rank-deficient R are not kept (they would block the
    # layer for nothing).
    needed = threshold * total - explained - 1e-12 * total
    if needed <= 0:
        return basis
    energy = torch.cumsum(s.square(), 0)
    first_enough = int(torch.searchsorted(energy, torch.tensor(needed, dtype=energy.dtype)))
    k = min(first_enough + 1, len(s), r.shape[0] - basis.shape[1])
    if k == 0:
        return basis
    grown = torch.cat([basis, u[:, :k]], dim=1)
    return torch.linalg.qr(grown).Q  # re-orthonormalised: rounding drifts over many tasks


class GPM(ContinualMethod):
    """`gpm`: per-layer input bases, and every later step projected off them (docstring)."""

    name = "gpm"

    @classmethod
    def check_config(cls, config: TrainConfig) -> None:
        super().check_config(config)
        if config.learner == "sac" and config.sac.update_backend != "autograd":
            # Not a correctness need (the projection acts on the weights after any step), but
            # one configuration to measure; the manual backends are for throughput studies.
            raise ConfigError("method gpm runs with --update-backend autograd")

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        # "network.layer index" -> basis (features + 1, k), float64
        self.bases: dict[str, torch.Tensor] = {}
        self.stats: dict[int, dict[str, float]] = {}
        self._before: list[torch.Tensor] = []

    def networks(self, sac: SAC) -> dict[str, nn.Module]:
        if self.config.learner in CLONING_LEARNERS:
            return {"actor": sac.actor}
        return {"actor": sac.actor, "critic1": sac.critic1, "critic2": sac.critic2}

    def _layers(self, sac: SAC) -> list[tuple[str, nn.Module]]:
        """(name, module) of every protected layer: the kernels, then the LayerNorms."""
        out = []
        for net_name, net in self.networks(sac).items():
            for i, layer in enumerate(net.trunk):
                if isinstance(layer, nn.Linear | nn.LayerNorm):
                    out.append((f"{net_name}.{i}", layer))
        return out

    def _trunk_inputs(self, sac: SAC, ctx: TaskContext) -> dict[str, torch.Tensor]:
        """Every protected kernel's inputs on `gpm_samples` of the task's transitions."""
        batch = ctx.buffer.sample(ctx.rng, self.config.reg.gpm_samples, sac.device)
        out = {}
        with torch.no_grad():
            for net_name, net in self.networks(sac).items():
                if net is sac.actor:
                    x = batch.obs
                    if net.normalises:
                        x = (x - net.obs_shift) * net.obs_scale
                else:
                    x = torch.cat([batch.obs, batch.action], dim=-1)
                kernels = [i for i, layer in enumerate(net.trunk) if isinstance(layer, nn.Linear)]
                for i, inputs in zip(kernels, layer_inputs(net.trunk, x), strict=True):
                    ones = torch.ones(len(inputs), 1, dtype=inputs.dtype, device=inputs.device)
                    out[f"{net_name}.{i}"] = torch.cat([inputs, ones], dim=1)
        return out

    def threshold(self, task: int) -> float:
        reg = self.config.reg
        return min(1.0, reg.gpm_threshold + reg.gpm_threshold_step * task)

    def on_task_end(self, ctx: TaskContext) -> None:
        super().on_task_end(ctx)
        threshold = self.threshold(ctx.index)
        for name, inputs in self._trunk_inputs(ctx.sac, ctx).items():
            self.bases[name] = extend_basis(self.bases.get(name), inputs.cpu(), threshold)
        self.stats[ctx.index] = {
            "basis_floats": float(sum(b.numel() for b in self.bases.values())),
            "basis_fill": round(max(b.shape[1] / b.shape[0] for b in self.bases.values()), 4),
        }

    # ----------------------------------------------------------------- the projected step
    def adjust_gradients(self, learner, batch) -> None:
        if not self._finished:
            return
        # The weights before the step: after it, their change is projected.
        self._before = [
            p.detach().clone()
            for _, layer in self._layers(_sac_of(learner))
            for p in (layer.weight, layer.bias)
        ]

    def after_step(self, learner) -> None:
        if not self._finished:
            return
        before = iter(self._before)
        with torch.no_grad():
            for name, layer in self._layers(_sac_of(learner)):
                w0, b0 = next(before), next(before)
                if isinstance(layer, nn.LayerNorm):  # frozen after task 0
                    layer.weight.copy_(w0)
                    layer.bias.copy_(b0)
                    continue
                basis = self.bases[name].to(layer.weight.device, layer.weight.dtype)
                step = torch.cat([layer.weight - w0, (layer.bias - b0)[:, None]], dim=1)
                step = step - (step @ basis) @ basis.T
                layer.weight.copy_(w0 + step[:, :-1])
                layer.bias.copy_(b0 + step[:, -1])

    # ----------------------------------------------------------------- what it keeps
    def buffer_size_per_task(self) -> dict[int, int]:
        return dict.fromkeys(self._finished, 0)  # no transitions: bases

    def memory_stats(self) -> dict[int, dict[str, float]]:
        return self.stats

    def state_arrays(self) -> dict[str, np.ndarray]:
        arrays = super().state_arrays()
        for name, basis in self.bases.items():
            arrays[f"gpm_basis.{name}"] = basis.numpy()
        arrays["gpm_stats"] = np.str_(json.dumps({str(k): v for k, v in self.stats.items()}))
        return arrays

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        for key, value in arrays.items():
            kind, _, name = key.partition(".")
            if kind == "gpm_basis":
                self.bases[name] = torch.from_numpy(np.array(value))
        raw = json.loads(str(arrays["gpm_stats"])) if "gpm_stats" in arrays else {}
        self.stats = {int(k): v for k, v in raw.items()}
