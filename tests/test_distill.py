import numpy as np
import pytest

from ecd_robot.distill.experience import DistillConfig, DistilledSet, distill_experience
from ecd_robot.errors import ConfigError


def synthetic(n: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A smooth policy-like map from 12-D states (3 dims constant, like zero padding)."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-1, 1, size=(n, 12)).astype(np.float32)
    obs[:, 6:9] = 0.0
    w = rng.normal(size=(12, 4))
    action = np.tanh(np.sin(2 * obs) @ w).astype(np.float32)
    return obs, action


SMALL = dict(size=60, iterations=80, networks=2, width=64, val_every=20, krr_batch=512)


@pytest.mark.parametrize("frechet_weight", [0.0, 1.0])
def test_distillation_lowers_held_out_krr_error(frechet_weight):
    obs, action = synthetic()
    result = distill_experience(obs, action, DistillConfig(frechet_weight=frechet_weight, **SMALL))
    assert result.log["final"]["val_krr"] < 0.8 * result.log["initial"]["val_krr"]
    assert result.obs.shape == (60, 12) and result.action.shape == (60, 4)
    # states stay inside the source box; constant dimensions are never moved
    assert (result.obs >= obs.min(0) - 1e-4).all() and (result.obs <= obs.max(0) + 1e-4).all()
    np.testing.assert_allclose(result.obs[:, 6:9], 0.0, atol=1e-6)
    assert np.abs(result.action).max() <= 1.0 + 1e-6
    if frechet_weight:
        assert result.log["final"]["val_frechet"] < result.log["initial"]["val_frechet"]


def test_distillation_is_seeded_and_round_trips(tmp_path):
    obs, action = synthetic(1500)
    cfg = DistillConfig(**{**SMALL, "iterations": 20})
    a = distill_experience(obs, action, cfg)
    b = distill_experience(obs, action, cfg)
    np.testing.assert_array_equal(a.obs, b.obs)
    a.save(tmp_path / "d.npz")
    back = DistilledSet.load(tmp_path / "d.npz")
    np.testing.assert_array_equal(back.obs, a.obs)
    assert back.log["best_iteration"] == a.log["best_iteration"]


def test_bad_sources_fail_clearly():
    obs, action = synthetic(100)
    with pytest.raises(ConfigError, match="cannot be distilled from 100"):
        distill_experience(obs, action, DistillConfig(size=1000))
    with pytest.raises(ConfigError, match="empty"):
        distill_experience(obs[:0], action[:0], DistillConfig(size=10))
    bad = obs.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        distill_experience(bad, action, DistillConfig(size=10))
    with pytest.raises(ConfigError, match="expected obs"):
        distill_experience(obs, action[:50], DistillConfig(size=10))


def test_load_source_from_a_run_buffer(tmp_path):
    from ecd_robot.distill.experience import load_source
    from ecd_robot.rl.replay import ReplayBuffer

    buf = ReplayBuffer(12, 4, capacity=10)
    for i in range(6):
        buf.add(np.full(12, i), np.zeros(4), 0.0, np.zeros(12), False, task=i // 3)
    buf.save(tmp_path / "buffer.npz")
    obs, _, described = load_source(tmp_path / "buffer.npz")
    assert described["task_index"] == 1 and obs[:, 0].tolist() == [3, 4, 5]
    obs, _, _ = load_source(tmp_path / "buffer.npz", task_index=0)
    assert obs[:, 0].tolist() == [0, 1, 2]
    with pytest.raises(ConfigError, match="task index 4"):
        load_source(tmp_path / "buffer.npz", task_index=4)


def test_eq1_sums_over_the_rows_so_lambda_weighs_the_frechet_term_as_in_the_paper():
    """Summed over the source rows (Eq. 1), the KRR term's gradient is N times the mean's.
    Adam does not see a constant factor, so without the Frechet term both reductions take the
    same path; with it, the mean lets lambda = 1 count N times more than the paper's balance."""
    obs, action = synthetic(1500)
    small = {**SMALL, "iterations": 30}
    runs = {
        (reduction, weight): distill_experience(
            obs, action, DistillConfig(frechet_weight=weight, krr_reduction=reduction, **small)
        )
        for reduction in ("sum", "mean")
        for weight in (0.0, 1.0)
    }
    np.testing.assert_allclose(runs["sum", 0.0].obs, runs["mean", 0.0].obs, atol=1e-3)
    assert np.abs(runs["sum", 1.0].obs - runs["mean", 1.0].obs).max() > 1e-2
    # The sum's balance is nearly KRR alone; the mean's is not.
    near = np.abs(runs["sum", 1.0].obs - runs["sum", 0.0].obs).max()
    far = np.abs(runs["mean", 1.0].obs - runs["mean", 0.0].obs).max()
    assert near < far


def test_an_unknown_krr_reduction_is_refused_by_name():
    obs, action = synthetic(500)
    with pytest.raises(ConfigError, match="KRR reduction"):
        distill_experience(obs, action, DistillConfig(krr_reduction="median", **SMALL))


# ----------------------------------------------------------------------------- mtt, ofss
def unrolled_small(rule: str, **over):
    from ecd_robot.distill.unrolled import UnrolledConfig

    base = dict(rule=rule, size=40, iterations=60, width=32, depth=2, syn_batch=40,
                experts=2, trajectory_epochs=6, expert_epochs=2, max_start_epoch=3,
                eval_steps=100, val_every=20, lr_data=3e-2)  # fmt: skip
    return UnrolledConfig(**{**base, **over})


def test_mtt_brings_the_students_steps_closer_to_the_experts_trajectory():
    import torch

    from ecd_robot.distill.experience import SourceData
    from ecd_robot.distill.unrolled import (
        distill_unrolled,
        expert_trajectories,
        init_params,
        sgd_steps,
        unflatten,
    )

    obs, action = synthetic(2000)
    cfg = unrolled_small("mtt")
    result = distill_unrolled(obs, action, cfg)
    # The matching loss from the same expert start, before and after: the distilled set's N
    # steps land nearer the expert's M epochs later.
    rng = np.random.default_rng(cfg.seed)
    src = SourceData(obs, action, cfg.val_fraction, cfg.val_rows, rng)
    start_set = src.initial_set(cfg.init, cfg.size, rng, torch.Generator().manual_seed(cfg.seed))
    experts = expert_trajectories(cfg, src, torch.Generator().manual_seed(5))
    shapes = init_params(cfg, 12, 4, torch.Generator())
    final = (torch.from_numpy((result.obs - src.mean.numpy()) / src.std.numpy()).float(),
             torch.from_numpy(result.action - src.label_mean.numpy()).float())  # fmt: skip

    def matching(s, a):
        total = 0.0
        for trajectory in experts:
            for t in range(cfg.max_start_epoch):
                start, target = trajectory[t], trajectory[t + cfg.expert_epochs]
                gen = torch.Generator().manual_seed(t)
                params = unflatten(start, shapes)
                end = sgd_steps(cfg, params, s, a, cfg.syn_steps, cfg.lr_teacher, gen, False)
                end = torch.cat([p.detach().reshape(-1) for p in end])
                total += float((end - target).square().sum() / (start - target).square().sum())
        return total

    assert result.log["best_iteration"] > 0
    assert matching(*final) < matching(*start_set)
    assert result.log["final"]["val_mse"] <= result.log["initial"]["val_mse"]
    assert (result.obs >= obs.min(0) - 1e-4).all() and (result.obs <= obs.max(0) + 1e-4).all()
    np.testing.assert_allclose(result.obs[:, 6:9], 0.0, atol=1e-6)  # constant dims stay
    assert np.abs(result.action).max() <= 1.0 + 1e-6


def test_ofss_lowers_the_real_data_loss_of_a_network_trained_on_its_set():
    obs, action = synthetic(2000)
    from ecd_robot.distill.unrolled import distill_unrolled

    result = distill_unrolled(obs, action, unrolled_small("ofss", inner_steps=100, eval_steps=100))
    curve = result.log["curve"]
    assert result.log["final"]["val_mse"] < result.log["initial"]["val_mse"]
    assert curve[-1]["loss"] < curve[1]["loss"]  # the outer objective fell
    assert result.obs.shape == (40, 12)


def test_ofss_carries_its_inner_network_and_starts_a_fresh_one_every_reset(monkeypatch):
    import torch

    from ecd_robot.distill import unrolled

    starts, ends = [], []
    sgd_steps = unrolled.sgd_steps

    def recording(cfg, params, x, y, steps, lr, gen, differentiable):
        out = sgd_steps(cfg, params, x, y, steps, lr, gen, differentiable)
        if differentiable:  # the outer objective's inner training, not the held-out score's
            starts.append(torch.cat([p.detach().reshape(-1) for p in params]))
            ends.append(torch.cat([p.detach().reshape(-1) for p in out]))
        return out

    monkeypatch.setattr(unrolled, "sgd_steps", recording)
    obs, action = synthetic(2000)
    cfg = unrolled_small("ofss", iterations=12, inner_steps=10, inner_reset_every=5)
    unrolled.distill_unrolled(obs, action, cfg)
    assert len(starts) == 12
    for i in range(1, 12):
        # Within a cycle each iteration goes on from the last one's trained network; a reset
        # (iterations 6 and 11) starts from a fresh one.
        assert torch.equal(starts[i], ends[i - 1]) == (i % 5 != 0), i


def test_ofss_whose_inner_networks_span_the_held_out_horizon_lowers_its_error():
    from ecd_robot.distill.unrolled import distill_unrolled

    obs, action = synthetic(2000)
    # 10 inner steps, 10 iterations per network: the 100 steps the held-out score trains.
    cfg = unrolled_small("ofss", inner_steps=10, inner_reset_every=10, eval_steps=100)
    result = distill_unrolled(obs, action, cfg)
    assert result.log["best_iteration"] > 0
    assert result.log["final"]["val_mse"] < result.log["initial"]["val_mse"]


def test_unrolled_settings_are_checked():
    from ecd_robot.distill.unrolled import distill_unrolled
    from ecd_robot.errors import UnknownNameError

    obs, action = synthetic(500)
    with pytest.raises(ConfigError, match="runs past the 6 epochs"):
        distill_unrolled(obs, action, unrolled_small("mtt", max_start_epoch=5))
    with pytest.raises(UnknownNameError, match="unknown unrolled distillation rule"):
        distill_unrolled(obs, action, unrolled_small("kip"))
    with pytest.raises(ConfigError, match="smaller --size"):
        distill_unrolled(obs[:30], action[:30], unrolled_small("ofss"))
    with pytest.raises(ConfigError, match="inner_reset_every must be positive"):
        distill_unrolled(obs, action, unrolled_small("ofss", inner_reset_every=0))
    bad = obs.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ConfigError, match="NaN"):
        distill_unrolled(bad, action, unrolled_small("mtt"))
