"""The pieces of the experience-distillation objective (paper Eqs. 1-5).

- conjugate-kernel features: the last hidden layer of freshly drawn random networks with the
  policy trunk's architecture (Eqs. 2-3), concatenated over networks and scaled so K = Phi Phi^T;
- kernel ridge regression from the distilled set to the original data (Eq. 1), solved in
  float64, in the dual (N_d x N_d) or primal (p x p) form, whichever is smaller;
- the Frechet distance between Gaussian fits of original and distilled features (Eq. 4), by the
  symmetric eigenvalue route, whose gradient has no 1/(l_i - l_j) terms and so stays finite.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

from ecd_robot.rl.network_constants import CONTINUAL_WORLD_NETWORK


class RandomTrunk:
    """A random network with the policy trunk's architecture (its leaky ReLU slope and
    LayerNorm epsilon too), used only as a feature map."""

    def __init__(
        self,
        in_dim: int,
        width: int,
        depth: int,
        generator: torch.Generator,
        leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"],
        layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"],
    ) -> None:
        self.leaky_slope, self.layer_norm_eps = leaky_slope, layer_norm_eps
        dims = [in_dim] + [width] * depth
        self.weights: list[torch.Tensor] = []
        self.biases: list[torch.Tensor] = []
        for fan_in, fan_out in itertools.pairwise(dims):
            # He-normal weights and small biases (RFAD's initialisation of kernel networks).
            w = torch.randn(fan_in, fan_out, generator=generator) * math.sqrt(2.0 / fan_in)
            self.weights.append(w)
            self.biases.append(torch.randn(fan_out, generator=generator) * 0.1)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        h = x @ self.weights[0] + self.biases[0]
        h = torch.tanh(nn.functional.layer_norm(h, h.shape[-1:], eps=self.layer_norm_eps))
        for w, b in zip(self.weights[1:], self.biases[1:], strict=True):
            h = nn.functional.leaky_relu(h @ w + b, self.leaky_slope)
        return h


def draw_networks(
    count: int,
    in_dim: int,
    width: int,
    depth: int,
    generator: torch.Generator,
    leaky_slope: float = CONTINUAL_WORLD_NETWORK["leaky_slope"],
    layer_norm_eps: float = CONTINUAL_WORLD_NETWORK["layer_norm_eps"],
) -> list[RandomTrunk]:
    return [
        RandomTrunk(in_dim, width, depth, generator, leaky_slope, layer_norm_eps)
        for _ in range(count)
    ]


def conjugate_features(
    networks: list[RandomTrunk], x: torch.Tensor, kernel_bias: float
) -> torch.Tensor:
    """Phi with Phi Phi^T = (1/M) sum_m phi_m phi_m^T / width + c (c as a constant column)."""
    return stack_features([net(x) for net in networks], kernel_bias)


def stack_features(per_network: list[torch.Tensor], kernel_bias: float) -> torch.Tensor:
    """The conjugate-kernel features from each network's last hidden layer (computed once)."""
    scale = 1.0 / math.sqrt(len(per_network) * per_network[0].shape[1])
    parts = [h * scale for h in per_network]
    rows = per_network[0].shape[0]
    parts.append(torch.full((rows, 1), math.sqrt(kernel_bias), dtype=per_network[0].dtype))
    return torch.cat(parts, dim=1)


def krr_fit_predict(
    phi_d: torch.Tensor, y_d: torch.Tensor, phi_o: torch.Tensor, ridge: float
) -> torch.Tensor:
    """Kernel ridge regression trained on (phi_d, y_d), predicting at phi_o.

    The ridge is `ridge * tr(K_dd) / N_d`, so it scales with the kernel. Everything in float64.
    """
    phi_d, y_d, phi_o = phi_d.double(), y_d.double(), phi_o.double()
    n, p = phi_d.shape
    trace = phi_d.square().sum()  # tr(Phi Phi^T)
    lam = ridge * trace / n
    # LU in float64 on the SPD system: its backward reuses the saved factors for one more
    # solve, where the Cholesky route's backward runs extra n^3 products (measured: a KRR-only
    # distillation step went from 0.53 s to 0.44 s, bench/distill_speed.py, loaded machine).
    if n <= p:  # dual: alpha = (K_dd + lam I)^-1 y_d ; prediction K_od alpha
        k_dd = phi_d @ phi_d.T
        alpha = torch.linalg.solve(k_dd + lam * torch.eye(n, dtype=torch.float64), y_d)
        # K_od alpha = Phi_o (Phi_d^T alpha): never form the (N_o x N_d) cross-kernel.
        return phi_o @ (phi_d.T @ alpha)
    # primal: w = (Phi^T Phi + lam I)^-1 Phi^T y_d ; prediction Phi_o w (same function)
    gram = phi_d.T @ phi_d + lam * torch.eye(p, dtype=torch.float64)
    return phi_o @ torch.linalg.solve(gram, phi_d.T @ y_d)


def krr_loss(
    phi_d: torch.Tensor, y_d: torch.Tensor, phi_o: torch.Tensor, y_o: torch.Tensor, ridge: float
) -> torch.Tensor:
    """Half the mean over original rows of the squared prediction error, summed over dims: Eq. 1
    per row (`distill_experience` scales it to the paper's sum over the whole set)."""
    pred = krr_fit_predict(phi_d, y_d, phi_o, ridge)
    return 0.5 * (y_o.double() - pred).square().sum(-1).mean()


def gaussian_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and unbiased covariance of rows, in float64."""
    x = x.double()
    mean = x.mean(0)
    centred = x - mean
    return mean, centred.T @ centred / (x.shape[0] - 1)


def sqrtm_psd(matrix: torch.Tensor) -> torch.Tensor:
    """Square root of a symmetric PSD matrix (eigenvalues clamped at 0)."""
    values, vectors = torch.linalg.eigh(matrix)
    return (vectors * values.clamp_min(0).sqrt()) @ vectors.T


def frechet_distance(
    mean_o: torch.Tensor,
    cov_o_sqrt: torch.Tensor,
    cov_o_trace: torch.Tensor,
    x_d: torch.Tensor,
    eps: float = 1e-8,
) -> torch.Tensor:
    """Eq. 4: |mu_o - mu_d|^2 + tr S_o + tr S_d - 2 tr (S_o^1/2 S_d S_o^1/2)^1/2.

    The original side comes precomputed (no gradient); eigenvalues of the symmetrised middle
    matrix are clamped at eps * its mean eigenvalue, so d sqrt(l)/dl stays finite.
    """
    mean_d, cov_d = gaussian_stats(x_d)
    middle = cov_o_sqrt @ cov_d @ cov_o_sqrt
    middle = 0.5 * (middle + middle.T)
    values = torch.linalg.eigvalsh(middle)
    floor = eps * values.detach().clamp_min(0).mean().clamp_min(1e-30)
    trace_sqrt = values.clamp_min(floor).sqrt().sum()
    fd = (mean_o - mean_d).square().sum() + cov_o_trace + torch.trace(cov_d) - 2.0 * trace_sqrt
    return fd.clamp_min(0.0)
