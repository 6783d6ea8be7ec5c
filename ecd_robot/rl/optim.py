"""`torch.optim.Adam(fused=True).step()` without its per-step Python overhead.

The fused kernel over the SAC's ~0.63 M parameters takes ~0.43 ms on one CPU core; the Python
around it in `Optimizer.step` (hooks, profiler scope, re-grouping the tensors, one `add_` per
step counter) adds ~0.2 ms more, ~2% of an update. `adam_step` calls the same kernel with the
same arguments once the optimiser's state exists, so its results are bitwise those of `step()`,
and the optimiser's state dict is untouched (checkpoints stay torch.optim's).
"""

from __future__ import annotations

import torch


def _plain_fused(optimizer: torch.optim.Optimizer) -> bool:
    """One Adam group, fused, with nothing `adam_step` does not reproduce."""
    if type(optimizer) is not torch.optim.Adam or len(optimizer.param_groups) != 1:
        return False
    g = optimizer.param_groups[0]
    return (
        bool(g.get("fused")) and not g.get("amsgrad") and g.get("weight_decay") == 0
        and not g.get("maximize") and not g.get("capturable") and not g.get("differentiable")
        and not g.get("decoupled_weight_decay")
        and isinstance(g["lr"], float) and isinstance(g["betas"][0], float)
        and isinstance(g["betas"][1], float)
    )  # fmt: skip


def adam_step(optimizer: torch.optim.Optimizer) -> None:
    """`optimizer.step()` for the gradients in `.grad`: the fused kernel called directly when
    the optimiser is a plain fused Adam whose state exists, else `step()` itself."""
    if not _plain_fused(optimizer):
        optimizer.step()
        return
    group = optimizer.param_groups[0]
    params = group["params"]
    states = [optimizer.state.get(p) for p in params]
    if any(not s for s in states) or any(p.grad is None for p in params):
        optimizer.step()  # the first step creates the state (and skips gradient-less params)
        return
    steps = [s["step"] for s in states]
    torch._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    torch._fused_adam_(
        params, [p.grad for p in params], [s["exp_avg"] for s in states],
        [s["exp_avg_sq"] for s in states], [], steps, amsgrad=False, lr=group["lr"],
        beta1=beta1, beta2=beta2, weight_decay=0.0, eps=group["eps"], maximize=False,
        grad_scale=None, found_inf=None,
    )  # fmt: skip
