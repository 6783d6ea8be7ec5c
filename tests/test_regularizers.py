"""The parameter regularisers `l2` and `ewc`: the penalty and its gradient, the Gaussian Fisher
against a plain per-state autograd computation, and real two-task runs, resumed exactly."""

import numpy as np
import pytest
import torch
from conftest import tiny_config

from ecd_robot.config import TrainConfig
from ecd_robot.continual.registry import check_train_config
from ecd_robot.continual.regularizers import (
    EWC,
    FISHER_FLOOR,
    L2Regularizer,
    gaussian_fisher_diagonal,
    trunk_parameters,
)
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError, TrainingInterrupted
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec


class Learner:
    def __init__(self, actor: MultiHeadActor) -> None:
        self.actor = actor


def small_actor(seed: int = 0) -> MultiHeadActor:
    torch.manual_seed(seed)
    return MultiHeadActor(NetworkSpec(12, 4, 3, hidden_size=16, hidden_layers=2))


def test_the_penalty_and_its_gradient_are_coef_w_theta_minus_theta_old():
    method = L2Regularizer(TrainConfig(method="l2"), 3)
    actor = small_actor()
    assert method.actor_loss(Learner(actor), None) is None  # nothing finished: no term
    old = {n: p.detach().clone() for n, p in trunk_parameters(actor).items()}
    weights = {n: torch.rand_like(p) for n, p in old.items()}
    method._old, method._weights = old, weights
    with torch.no_grad():
        for p in trunk_parameters(actor).values():
            p.add_(0.1 * torch.randn_like(p))
    penalty = method.actor_loss(Learner(actor), None)
    expected = sum((weights[n] * (p - old[n]).square()).sum() for n, p in
                   trunk_parameters(actor).items())  # fmt: skip
    torch.testing.assert_close(penalty, 1e5 * expected)
    penalty.backward()
    for name, p in trunk_parameters(actor).items():
        torch.testing.assert_close(p.grad, 2 * 1e5 * weights[name] * (p.detach() - old[name]))
    assert actor.mu.weight.grad is None  # the heads are never regularised


def test_the_fisher_is_the_gaussian_one_computed_state_by_state():
    actor = small_actor()
    obs = torch.randn(40, 12)  # more than one vectorised chunk
    ours = gaussian_fisher_diagonal(actor, obs, head=1)
    params = trunk_parameters(actor)
    reference = {n: torch.zeros_like(p) for n, p in params.items()}
    for state in obs:
        mu, log_std = actor(state[None], torch.tensor([1]))
        sigma = log_std.exp()
        for j in range(4):
            for value, factor in ((mu[0, j], 1.0), (sigma[0, j], 2.0)):
                grads = torch.autograd.grad(value, list(params.values()), retain_graph=True)
                for (n, _), g in zip(params.items(), grads, strict=True):
                    reference[n] += factor * g.square() / sigma[0, j].detach() ** 2
    for n in params:
        torch.testing.assert_close(ours[n], reference[n] / len(obs), rtol=1e-4, atol=1e-8)
    # Detached: an autograd graph through the heads once chained every chunk's Jacobian
    # together and kept them all (an 18 GB out-of-memory kill on Continual World's network).
    assert not any(value.requires_grad for value in ours.values())


@pytest.mark.parametrize("name", ["l2", "ewc"])
def test_each_regularizer_trains_two_tasks_and_resumes_exactly(tmp_path, name):
    config = tiny_config(method=name, eval_every=1000)  # one evaluation per task: cheaper
    config.reg.fisher_batches, config.reg.fisher_batch_size = 2, 64
    tasks = resolve_sequence(config.sequence)
    whole = RunDir.create(tmp_path / "whole", config, tasks)
    summary = Trainer(config, whole).run()
    assert summary["buffer_size_per_task"] == [0, 0]  # it keeps no transitions
    rows = whole.read_metrics()
    assert "method_actor_loss" in rows[-1]["train"]  # the penalty ran on task 1
    assert summary["memory_stats"]["0"]["regularizer_floats"] > 0

    cut = RunDir.create(tmp_path / "cut", config, tasks)
    with pytest.raises(TrainingInterrupted):
        Trainer(config, cut).run(stop_after_step=1500)  # after task 0's weights were taken
    Trainer.resume(cut).run()
    assert [r["success"] for r in cut.read_metrics()] == [r["success"] for r in rows]
    a = torch.load(whole.policy_path, weights_only=True)["actor"]
    b = torch.load(cut.policy_path, weights_only=True)["actor"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


def test_ewc_weights_are_floored_and_summed_over_tasks(tmp_path):
    config = tiny_config(method="ewc")
    config.reg.fisher_batches, config.reg.fisher_batch_size = 1, 32
    run = RunDir.create(tmp_path / "ewc", config, resolve_sequence(config.sequence))
    trainer = Trainer(config, run)
    trainer.run()
    method = trainer.method
    assert isinstance(method, EWC)
    for weights in method._weights.values():
        assert float(weights.min()) >= 2 * FISHER_FLOOR - 1e-12  # two tasks, each floored
    assert np.isfinite([float(w.sum()) for w in method._weights.values()]).all()


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [("ewc_coef", -1.0, "reg.ewc_coef"), ("l2_coef", float("nan"), "reg.l2_coef"),
     ("fisher_batches", 0, "reg.fisher_batches")],
)  # fmt: skip
def test_bad_regularizer_settings_are_refused_before_any_work(field, value, needle):
    config = tiny_config(method="ewc")
    setattr(config.reg, field, value)
    with pytest.raises(ConfigError, match=needle):
        check_train_config(config)
