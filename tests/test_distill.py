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
