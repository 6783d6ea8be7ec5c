"""The methods that protect weights instead of replaying data: PackNet's ownership and pruning
(old tasks' outputs bit-identical while a new task trains) and GPM's projected steps (the layers'
outputs on the stored inputs unchanged), each in real two-task runs resumed exactly."""

import copy

import numpy as np
import pytest
import torch
from conftest import tiny_config
from torch import nn

from ecd_robot.config import TrainConfig
from ecd_robot.continual.gpm import GPM, extend_basis, layer_inputs
from ecd_robot.continual.methods import TaskContext
from ecd_robot.continual.registry import check_train_config
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError, TrainingInterrupted
from ecd_robot.policy import load_policy
from ecd_robot.rl.bc import BehaviourCloning
from ecd_robot.rl.networks import FREE_OWNER, MultiHeadActor, NetworkSpec
from ecd_robot.rl.replay import ReplayBuffer
from ecd_robot.rl.sac import SAC
from ecd_robot.rl.settings import SACConfig


def outputs(actor: MultiHeadActor, obs: torch.Tensor, head: int) -> torch.Tensor:
    with torch.no_grad():
        mu, log_std = actor(obs, torch.full((len(obs),), head))
    return torch.cat([mu, log_std], dim=1)


def run_whole_and_cut(tmp_path, config: TrainConfig, stop_after: int):
    """The run uninterrupted, and the same run stopped after `stop_after` and resumed."""
    tasks = resolve_sequence(config.sequence)
    whole = RunDir.create(tmp_path / "whole", config, tasks)
    summary = Trainer(config, whole).run()
    cut = RunDir.create(tmp_path / "cut", config, tasks)
    with pytest.raises(TrainingInterrupted):
        Trainer(config, cut).run(stop_after_step=stop_after)
    Trainer.resume(cut).run()
    assert [r["success"] for r in cut.read_metrics()] == [
        r["success"] for r in whole.read_metrics()
    ]
    a = torch.load(whole.policy_path, weights_only=True)["actor"]
    b = torch.load(cut.policy_path, weights_only=True)["actor"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    return whole, summary


# ----------------------------------------------------------------------------- packnet
def test_packnet_leaves_the_old_tasks_outputs_bit_identical_and_resumes_exactly(tmp_path):
    config = tiny_config(method="packnet")
    whole, summary = run_whole_and_cut(tmp_path, config, stop_after=1400)
    assert summary["buffer_size_per_task"] == [0, 0]
    after_task0 = load_policy(whole.task_policy_path(0, "window-close-v3"))
    final = load_policy(whole.policy_path)
    obs = torch.randn(64, 12, generator=torch.Generator().manual_seed(0))
    # Task 1 trained the trunk's free half (and its own head) ...
    assert not torch.equal(outputs(after_task0.actor, obs, 1), outputs(final.actor, obs, 1))
    # ... and task 0's policy, read back from the released checkpoint, did not move a bit.
    assert torch.equal(outputs(after_task0.actor, obs, 0), outputs(final.actor, obs, 0))
    # Task 0 kept half of every kernel (1 / (tasks left + 1)), task 1 took the rest.
    for name in final.actor.owner_names:
        owner = getattr(final.actor, name)
        assert set(torch.unique(owner).tolist()) == {0, 1}
        assert abs(float((owner == 0).float().mean()) - 0.5) < 0.01
    stats = summary["memory_stats"]
    assert stats["0"]["owned_weights"] == stats["1"]["owned_weights"] > 0


def test_packnet_prunes_by_magnitude_and_a_pruned_weight_is_zero_and_free(tmp_path):
    config = tiny_config(method="packnet", sequence="window-close-v3,faucet-close-v3,push-v3")
    config.reg.packnet_retrain_fraction = 0.0  # the pruning alone
    tasks = resolve_sequence(config.sequence)
    trainer = Trainer(config, RunDir.create(tmp_path / "r", config, tasks))
    sac, method = trainer.sac, trainer.method
    layer = sac.actor.trunk[3]
    before = layer.weight.detach().clone()
    method._prune(sac, 0, 1.0 / 3)
    owner = sac.actor.owner_3
    kept = owner == 0
    assert abs(float(kept.float().mean()) - 1 / 3) < 0.01
    assert float(before.abs()[kept].min()) >= float(before.abs()[~kept].max())  # the largest
    assert torch.equal(layer.weight[~kept], torch.zeros(int((~kept).sum())))
    assert bool((owner[~kept] == FREE_OWNER).all())
    # The critics' targets mirror their critics' owners and zeros.
    assert torch.equal(sac.target1.owner_0, sac.critic1.owner_0)
    assert torch.equal(sac.target1.trunk[0].weight == 0, sac.critic1.trunk[0].weight == 0)


def test_packnet_settings_it_cannot_hold_are_refused_before_any_work():
    too_many = tiny_config(method="packnet", sequence="cw20")
    too_many.sac.hidden_size = 1  # a 12-weight first layer cannot give 20 tasks a weight each
    with pytest.raises(ConfigError, match="1/20 of every kernel"):
        check_train_config(too_many)
    manual = tiny_config(method="packnet")
    manual.sac.update_backend = "manual"
    with pytest.raises(ConfigError, match="update-backend autograd"):
        check_train_config(manual)
    bad = tiny_config(method="packnet")
    bad.reg.packnet_retrain_fraction = 1.5
    with pytest.raises(ConfigError, match="packnet_retrain_fraction"):
        check_train_config(bad)


def test_a_network_with_owners_shows_each_task_only_its_own_and_older_weights():
    spec = NetworkSpec(12, 4, 3, hidden_size=16, hidden_layers=2, weight_owners=True)
    torch.manual_seed(0)
    actor = MultiHeadActor(spec)
    with torch.no_grad():
        actor.owner_0[:, 6:] = 1  # the last inputs' weights belong to task 1
    obs = torch.randn(8, 12)
    plain = copy.deepcopy(actor)
    with torch.no_grad():
        plain.trunk[0].weight[:, 6:] = 0.0
    # Task 0 sees the layer without task 1's weights; task 1 sees all; mixed rows each theirs.
    torch.testing.assert_close(outputs(actor, obs, 0), outputs(plain, obs, 0), rtol=0, atol=0)
    assert not torch.allclose(outputs(actor, obs, 1), outputs(plain, obs, 1))
    mixed = torch.tensor([0, 1] * 4)
    mu, _ = actor(obs, mixed)
    torch.testing.assert_close(mu[::2], outputs(actor, obs[::2], 0)[:, :4])
    torch.testing.assert_close(mu[1::2], outputs(actor, obs[1::2], 1)[:, :4])
    # The owners are part of the state dict: a saved policy carries them.
    assert "owner_0" in actor.state_dict()
    with pytest.raises(ValueError, match="task indices"):
        actor.features(obs)


# ----------------------------------------------------------------------------- gpm
def test_the_basis_explains_the_threshold_share_and_grows_only_by_what_is_missing():
    g = torch.Generator().manual_seed(0)
    low_rank = torch.randn(40, 5, generator=g, dtype=torch.float64) @ torch.randn(
        5, 16, generator=g, dtype=torch.float64
    )  # rank 5
    basis = extend_basis(None, low_rank, 1.0)
    assert basis.shape == (16, 5)
    torch.testing.assert_close(basis.T @ basis, torch.eye(5, dtype=torch.float64))
    r = low_rank.double()
    torch.testing.assert_close(r @ basis @ basis.T, r)  # spans the data
    partial = extend_basis(None, low_rank, 0.5)
    energy = (r @ partial).square().sum() / r.square().sum()
    assert float(energy) >= 0.5 and partial.shape[1] < 5
    same = extend_basis(basis, low_rank[:10], 0.99)  # nothing new: nothing added
    assert same.shape == basis.shape
    new = torch.randn(40, 16, generator=g)
    grown = extend_basis(basis, new, 0.9)
    assert 5 < grown.shape[1] <= 16
    explained = (new.double() @ grown).square().sum() / new.double().square().sum()
    assert float(explained) >= 0.9 - 1e-9


def gpm_setup(threshold: float):
    """A bc-learner GPM over a small actor whose task 0 has just ended on 20 random states;
    returns (method, sac, learner, the states' layer inputs)."""
    config = TrainConfig(method="gpm", learner="bc", sequence="window-close-v3,faucet-close-v3")
    config.reg.gpm_threshold, config.reg.gpm_samples = threshold, 20
    torch.manual_seed(0)
    sac = SAC(NetworkSpec(12, 4, 2, hidden_size=32, hidden_layers=3), SACConfig(lr=1e-2))
    buffer = ReplayBuffer(12, 4, 20)
    g = np.random.default_rng(0)
    for _ in range(20):
        buffer.add(g.normal(size=12), g.uniform(-1, 1, 4), 0.0, g.normal(size=12), False, 0)
    method = GPM(config, 2)
    rng = np.random.default_rng(1)
    sampled = copy.deepcopy(rng).integers(0, 20, size=20)  # what the method will sample
    ctx = TaskContext(0, "window-close-v3", ("window-close-v3", "faucet-close-v3"), sac, buffer,
                      rng, config)  # fmt: skip
    method.on_task_end(ctx)
    states = torch.from_numpy(buffer.arrays()["obs"][sampled])
    return method, sac, BehaviourCloning(sac), states


def layer_outputs(actor: MultiHeadActor, states: torch.Tensor) -> list[torch.Tensor]:
    with torch.no_grad():
        linears = [layer for layer in actor.trunk if isinstance(layer, nn.Linear)]
        return [lin(x) for lin, x in zip(linears, layer_inputs(actor.trunk, states), strict=True)]


def train_task1(learner: BehaviourCloning, hooks, steps: int = 20) -> None:
    g = torch.Generator().manual_seed(2)
    from ecd_robot.rl.replay import Batch

    for _ in range(steps):
        obs = torch.randn(32, 12, generator=g)
        action = torch.rand(32, 4, generator=g) * 2 - 1
        zeros = torch.zeros(32)
        batch = Batch(obs, action, zeros, obs, zeros, torch.ones(32, dtype=torch.long))
        learner.update(batch, hooks)


def test_a_projected_adam_step_leaves_every_layers_outputs_on_the_stored_inputs():
    method, sac, learner, states = gpm_setup(threshold=1.0)
    before = layer_outputs(sac.actor, states)
    head1 = outputs(sac.actor, states, 1)
    train_task1(learner, method)
    after = layer_outputs(sac.actor, states)
    for b, a in zip(before, after, strict=True):
        assert float((a - b).norm() / b.norm()) <= 1e-6
    assert not torch.allclose(outputs(sac.actor, states, 1), head1)  # task 1 still learns
    # Without the projection the same steps move the first layers far.
    method, sac, learner, states = gpm_setup(threshold=1.0)
    train_task1(learner, None)
    moved = layer_outputs(sac.actor, states)
    assert float((moved[1] - before[1]).norm() / before[1].norm()) > 1e-2


def test_gpm_and_clonex_resume_exactly(tmp_path):
    for name in ("gpm", "clonex"):
        config = tiny_config(method=name, eval_every=1000)  # one evaluation per task: cheaper
        config.replay.memory_size = 50
        config.replay.clonex_probe_episodes = 1
        whole, summary = run_whole_and_cut(tmp_path / name, config, stop_after=1400)
        if name == "gpm":
            assert summary["buffer_size_per_task"] == [0, 0]
            stats = summary["memory_stats"]
            assert 0 < stats["0"]["basis_floats"] < stats["1"]["basis_floats"]
        else:
            assert summary["buffer_size_per_task"] == [50, 50]
            assert "method_actor_loss" in whole.read_metrics()[-1]["train"]


def test_each_new_methods_settings_outside_their_range_are_refused():
    cases = (("gpm", "reg", "gpm_threshold", 0.0), ("gpm", "reg", "gpm_threshold", 1.2),
             ("gpm", "reg", "gpm_threshold_step", -0.1), ("gpm", "reg", "gpm_samples", 0),
             ("clonex", "replay", "clonex_probe_episodes", -1),
             ("ofss", "replay", "ofss_reset_every", 0))  # fmt: skip
    for method, section, field, value in cases:
        config = tiny_config(method=method)
        setattr(getattr(config, section), field, value)
        with pytest.raises(ConfigError, match=f"{section}.{field}"):
            check_train_config(config)
