import numpy as np
import pytest
import scipy.linalg
import torch
from sklearn.kernel_ridge import KernelRidge

from ecd_robot.distill.kernels import (
    conjugate_features,
    draw_networks,
    frechet_distance,
    gaussian_stats,
    krr_fit_predict,
    krr_loss,
    sqrtm_psd,
)


def features(n: int, seed: int, dim: int = 12) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    nets = draw_networks(2, dim, 32, 4, torch.Generator().manual_seed(99))
    x = torch.randn(n, dim, generator=g)
    return x, conjugate_features(nets, x, kernel_bias=0.01)


@pytest.mark.parametrize("n_distilled", [20, 200])  # dual (n <= p) and primal (n > p) forms
def test_krr_matches_sklearn_kernel_ridge(n_distilled):
    _, phi_d = features(n_distilled, 0)
    _, phi_o = features(50, 1)
    y_d = torch.randn(n_distilled, 4, generator=torch.Generator().manual_seed(2))
    ridge = 1e-3
    ours = krr_fit_predict(phi_d, y_d, phi_o, ridge).numpy()
    phi_d64, phi_o64 = phi_d.double(), phi_o.double()
    k_dd = (phi_d64 @ phi_d64.T).numpy()
    lam = ridge * np.trace(k_dd) / n_distilled
    reference = KernelRidge(alpha=lam, kernel="precomputed").fit(k_dd, y_d.double().numpy())
    expected = reference.predict((phi_o64 @ phi_d64.T).numpy())
    np.testing.assert_allclose(ours, expected, rtol=1e-6, atol=1e-8)


def test_kernel_includes_the_bias_term():
    nets = draw_networks(3, 12, 16, 2, torch.Generator().manual_seed(0))
    x = torch.randn(5, 12)
    phi = conjugate_features(nets, x, kernel_bias=0.5)
    expected = sum(net(x) @ net(x).T for net in nets) / (3 * 16) + 0.5
    torch.testing.assert_close(phi @ phi.T, expected, rtol=1e-5, atol=1e-5)


def textbook_frechet(x_o: np.ndarray, x_d: np.ndarray) -> float:
    mu_o, mu_d = x_o.mean(0), x_d.mean(0)
    s_o, s_d = np.cov(x_o, rowvar=False), np.cov(x_d, rowvar=False)
    covmean = scipy.linalg.sqrtm(s_o @ s_d).real
    return float(np.sum((mu_o - mu_d) ** 2) + np.trace(s_o + s_d - 2 * covmean))


def frechet_of(x_o: torch.Tensor, x_d: torch.Tensor) -> torch.Tensor:
    mean_o, cov_o = gaussian_stats(x_o)
    return frechet_distance(mean_o, sqrtm_psd(cov_o), torch.trace(cov_o), x_d)


def test_frechet_matches_scipy_sqrtm():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(8, 8)), rng.normal(size=(8, 8))
    x_o = rng.normal(size=(500, 8)) @ a
    x_d = rng.normal(size=(300, 8)) @ b + 0.5
    ours = float(frechet_of(torch.from_numpy(x_o), torch.from_numpy(x_d)))
    assert ours == pytest.approx(textbook_frechet(x_o, x_d), rel=1e-6)
    same = float(frechet_of(torch.from_numpy(x_o), torch.from_numpy(x_o)))
    assert same == pytest.approx(0.0, abs=1e-6)


def test_frechet_gradient_finite_for_near_singular_covariances():
    rng = np.random.default_rng(1)
    x_o = torch.from_numpy(rng.normal(size=(400, 6)))
    low_rank = rng.normal(size=(50, 2)) @ rng.normal(size=(2, 6))  # rank 2 in 6-D
    x_d = torch.from_numpy(low_rank + 1e-9 * rng.normal(size=(50, 6))).requires_grad_(True)
    frechet_of(x_o, x_d).backward()
    assert torch.isfinite(x_d.grad).all()
    x_dup = torch.from_numpy(np.repeat(rng.normal(size=(1, 6)), 10, axis=0)).requires_grad_(True)
    frechet_of(x_o, x_dup).backward()  # a collapsed set: zero covariance
    assert torch.isfinite(x_dup.grad).all()


def test_krr_loss_is_differentiable_in_the_distilled_set():
    nets = draw_networks(2, 12, 32, 4, torch.Generator().manual_seed(0))
    s_d = torch.randn(30, 12, requires_grad=True)
    y_d = torch.randn(30, 4, requires_grad=True)
    x_o, y_o = torch.randn(100, 12), torch.randn(100, 4)
    loss = krr_loss(
        conjugate_features(nets, s_d, 0.01), y_d, conjugate_features(nets, x_o, 0.01), y_o, 1e-3
    )
    loss.backward()
    assert torch.isfinite(s_d.grad).all() and s_d.grad.abs().sum() > 0
    assert torch.isfinite(y_d.grad).all() and y_d.grad.abs().sum() > 0
