import copy

import numpy as np
import pytest
import torch

from ecd_robot.errors import NonFiniteLossError
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec, select_heads
from ecd_robot.rl.replay import Batch, ReplayBuffer
from ecd_robot.rl.sac import SAC
from ecd_robot.rl.settings import SACConfig, cw_target_entropy


def make_batch(n: int, task: int, seed: int = 0, obs_dim: int = 12) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, obs_dim, generator=g),
        action=torch.rand(n, 4, generator=g) * 2 - 1,
        reward=torch.randn(n, generator=g),
        next_obs=torch.randn(n, obs_dim, generator=g),
        done=torch.zeros(n),
        task=torch.full((n,), task, dtype=torch.long),
    )


def test_network_shapes_and_layers():
    spec = NetworkSpec(obs_dim=12, action_dim=4, num_tasks=3)
    actor = MultiHeadActor(spec)
    kinds = [type(m).__name__ for m in actor.trunk]
    assert kinds == ["Linear", "LayerNorm", "Tanh"] + ["Linear", "LeakyReLU"] * 3
    assert actor.trunk[0].in_features == 12  # the task id is not a trunk input
    mu, log_std = actor(torch.zeros(5, 12), torch.tensor([0, 1, 2, 1, 0]))
    assert mu.shape == log_std.shape == (5, 4)
    action, logp = actor.sample(torch.zeros(5, 12), torch.zeros(5, dtype=torch.long))
    assert action.abs().max() <= 1 and logp.shape == (5,)
    assert abs(cw_target_entropy(4) - (-4.0)) < 0.01


def test_select_heads_picks_each_rows_task():
    out = torch.arange(2 * 3 * 4, dtype=torch.float32).view(2, 12)
    picked = select_heads(out, torch.tensor([2, 0]), 4)
    torch.testing.assert_close(picked, torch.tensor([[8.0, 9, 10, 11], [12, 13, 14, 15]]))


def test_log_prob_matches_torch_distributions():
    spec = NetworkSpec(obs_dim=12, action_dim=4, num_tasks=1)
    actor = MultiHeadActor(spec)
    obs, task = torch.randn(64, 12), torch.zeros(64, dtype=torch.long)
    torch.manual_seed(0)
    _action, logp = actor.sample(obs, task)
    mu, log_std = actor(obs, task)
    torch.manual_seed(0)
    u = mu + log_std.exp() * torch.randn(mu.shape)
    dist = torch.distributions.Normal(mu, log_std.exp())
    expected = dist.log_prob(u).sum(-1) - torch.log(1 - torch.tanh(u) ** 2 + 1e-12).sum(-1)
    torch.testing.assert_close(logp, expected, atol=1e-3, rtol=1e-4)


def test_update_lowers_critic_loss_on_fixed_batch():
    torch.manual_seed(0)
    sac = SAC(NetworkSpec(12, 4, 2, hidden_size=64), SACConfig())
    batch = make_batch(128, task=1)
    first = float(sac.update(batch).critic_loss)
    for _ in range(150):
        last = float(sac.update(batch).critic_loss)
    assert last < 0.5 * first


def test_update_moves_only_the_active_heads():
    torch.manual_seed(0)
    sac = SAC(NetworkSpec(12, 4, 3, hidden_size=32), SACConfig())
    before = {
        name: {k: v.clone() for k, v in getattr(sac, name).state_dict().items()}
        for name in ("actor", "critic1", "critic2")
    }
    alpha_before = sac.log_alpha.detach().clone()
    for seed in range(3):
        sac.update(make_batch(64, task=1, seed=seed))
    a = 4
    for name, heads in (
        ("actor", ("mu", "log_std")),
        ("critic1", ("head",)),
        ("critic2", ("head",)),
    ):
        after = getattr(sac, name).state_dict()
        assert not torch.equal(after["trunk.0.weight"], before[name]["trunk.0.weight"])
        for head in heads:
            w_new, w_old = after[f"{head}.weight"], before[name][f"{head}.weight"]
            width = a if name == "actor" else 1
            rows = lambda t, w=width: slice(t * w, (t + 1) * w)  # noqa: E731
            assert not torch.equal(w_new[rows(1)], w_old[rows(1)])
            for other in (0, 2):
                torch.testing.assert_close(w_new[rows(other)], w_old[rows(other)], rtol=0, atol=0)
    changed = sac.log_alpha.detach() != alpha_before
    assert changed.tolist() == [False, True, False]


def test_critic_gradients_come_from_the_critic_loss_only():
    torch.manual_seed(0)
    sac = SAC(NetworkSpec(12, 4, 1, hidden_size=16), SACConfig())
    ref = copy.deepcopy(sac)  # pre-update weights
    batch = make_batch(32, task=0)
    torch.manual_seed(1)
    sac.update(batch)
    torch.manual_seed(1)  # replay the update's noise: the target's action sample comes first
    with torch.no_grad():
        next_action, next_logp = ref.actor.sample(batch.next_obs, batch.task)
        q_next = torch.min(
            ref.target1(batch.next_obs, next_action, batch.task),
            ref.target2(batch.next_obs, next_action, batch.task),
        )
        alpha = ref.log_alpha.exp()[batch.task]
        backup = batch.reward + 0.99 * (q_next - alpha * next_logp)
    q1 = ref.critic1(batch.obs, batch.action, batch.task)
    expected = torch.autograd.grad((q1 - backup).square().mean(), list(ref.critic1.parameters()))
    for got, want in zip(sac.critic1.parameters(), expected, strict=True):
        torch.testing.assert_close(got.grad, want, atol=1e-6, rtol=1e-4)


def test_non_finite_loss_is_caught_before_the_step():
    sac = SAC(NetworkSpec(12, 4, 1, hidden_size=16), SACConfig())
    batch = make_batch(16, task=0)
    batch.reward[3] = float("nan")
    weights = sac.actor.trunk[0].weight.clone()
    with pytest.raises(NonFiniteLossError):
        sac.update(batch)
    torch.testing.assert_close(sac.actor.trunk[0].weight, weights, rtol=0, atol=0)


def test_replay_buffer_fifo_and_save_load(tmp_path):
    buf = ReplayBuffer(3, 4, capacity=5)
    for i in range(7):
        buf.add(np.full(3, i), np.zeros(4), float(i), np.full(3, i + 1), False, i % 2)
    assert len(buf) == 5
    assert buf.arrays()["reward"].tolist() == [2, 3, 4, 5, 6]  # oldest overwritten first
    buf.save(tmp_path / "b.npz")
    other = ReplayBuffer(3, 4, capacity=5)
    other.load(tmp_path / "b.npz")
    assert other.arrays()["reward"].tolist() == [2, 3, 4, 5, 6] and other.ptr == buf.ptr
    rng = np.random.default_rng(0)
    batch = other.sample(rng, 8, torch.device("cpu"))
    assert batch.obs.shape == (8, 3) and batch.task.dtype == torch.long
