"""The hand-written SAC gradients equal autograd's, and every update backend trains the same."""

import dataclasses

import numpy as np
import pytest
import torch

from ecd_robot.config import SACConfig, TrainConfig
from ecd_robot.continual.memory import TaskMemory
from ecd_robot.continual.replay_methods import PolicyDistillation
from ecd_robot.errors import ConfigError, NonFiniteLossError
from ecd_robot.rl.manual_grad import sac_gradients
from ecd_robot.rl.networks import NetworkSpec
from ecd_robot.rl.replay import Batch
from ecd_robot.rl.sac import SAC

SPEC = NetworkSpec(12, 4, 3, hidden_size=32)


def batch(n: int, task: torch.Tensor, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        obs=torch.randn(n, 12, generator=g),
        action=torch.rand(n, 4, generator=g) * 2 - 1,
        reward=torch.randn(n, generator=g),
        next_obs=torch.randn(n, 12, generator=g),
        done=(torch.rand(n, generator=g) < 0.2).float(),
        task=task,
    )


def autograd_gradients(sac: SAC, b: Batch, next_noise, noise):
    """Reference: sac_losses with the given noise, differentiated by autograd as update() does."""
    draws = iter([next_noise, noise])
    real = torch.randn
    torch.randn = lambda *args, **kwargs: next(draws).clone()
    try:
        critic, actor, alpha = sac.sac_losses(b)
    finally:
        torch.randn = real
    actor_grads = torch.autograd.grad(actor, sac.actor_params, retain_graph=True)
    other = torch.autograd.grad(critic + alpha, [*sac.critic_params, sac.log_alpha])
    return (critic, actor, alpha), [*actor_grads, *other]


@pytest.mark.parametrize(
    "task", [torch.full((64,), 1), torch.arange(64) % 3], ids=["one task", "mixed tasks"]
)
@pytest.mark.parametrize("clamped", [False, True], ids=["free", "log-std clamped"])
def test_manual_gradients_equal_autograd(task, clamped):
    torch.manual_seed(0)
    sac = SAC(SPEC, SACConfig())
    if clamped:  # push some log-std outputs past log_std_max: their gradient must vanish
        with torch.no_grad():
            sac.actor.log_std.bias[::2] += 3.0
    b = batch(64, task)
    g = torch.Generator().manual_seed(1)
    next_noise, noise = torch.randn(64, 4, generator=g), torch.randn(64, 4, generator=g)
    losses, want = autograd_gradients(sac, b, next_noise, noise)
    got = sac_gradients(sac, b, next_noise, noise)
    for a, m in zip(losses, (got.critic_loss, got.actor_loss, got.alpha_loss), strict=True):
        torch.testing.assert_close(m, a.detach(), rtol=1e-5, atol=1e-5)
    mine = [*got.actor, *got.critic1, *got.critic2, got.log_alpha]
    assert len(mine) == len(want)
    for m, w in zip(mine, want, strict=True):
        torch.testing.assert_close(m, w, rtol=1e-4, atol=1e-6)


def pd_hooks(sac: SAC, cls: type[PolicyDistillation] = PolicyDistillation) -> PolicyDistillation:
    method = cls(TrainConfig(sequence="cw10", method="pd"), SPEC.num_tasks)
    obs = torch.randn(50, 12, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        mu, log_std = sac.actor(obs, torch.zeros(50, dtype=torch.long))
    method.bank.add(TaskMemory(
        task_index=0, task_name="hammer-v3", obs=obs.numpy(), next_obs=obs.numpy(),
        action=np.zeros((50, 4), np.float32), reward=np.zeros(50, np.float32),
        done=np.zeros(50, np.float32), mu_old=mu.numpy() + 0.3, log_std_old=log_std.numpy(),
    ))  # fmt: skip
    method._rng = np.random.default_rng(0)
    return method


@pytest.mark.parametrize(
    "backend,tasks",
    [("manual", "one"), ("compiled", "one"), ("compiled", "mixed")],
    ids=["manual", "compiled", "compiled, mixed heads"],
)
def test_backends_train_like_autograd_including_a_methods_kl_term(backend, tasks):
    task = torch.full((32,), 1) if tasks == "one" else torch.arange(32) % 3
    torch.manual_seed(0)
    reference = SAC(SPEC, SACConfig(update_backend="autograd"))
    other = SAC(SPEC, dataclasses.replace(SACConfig(), update_backend=backend))
    other.load_state_dict(reference.state_dict())
    hooks = {id(reference): pd_hooks(reference), id(other): pd_hooks(other)}
    for sac in (reference, other):
        torch.manual_seed(7)  # the same noise stream: both backends draw it in the same order
        for step in range(4):
            b = batch(32, task, seed=step)
            stats = sac.update(b, hooks[id(sac)]).as_floats()
        sac.last_stats = stats
    for p, q in zip(reference.actor.parameters(), other.actor.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
    for p, q in zip(reference.target1.parameters(), other.target1.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
    for key, value in reference.last_stats.items():
        assert other.last_stats[key] == pytest.approx(value, rel=1e-4, abs=1e-5), key


class KlAndExtraTerm(PolicyDistillation):
    """A method with both actor hooks: the pd KL and another actor term (through autograd)."""

    name = "pd_plus"

    def actor_loss(self, sac, batch):
        mu, _ = sac.actor(batch.obs, batch.task)
        return 0.1 * mu.square().mean()


@pytest.mark.parametrize("backend", ["manual", "compiled"])
def test_every_backend_applies_actor_kl_and_actor_loss_together(backend):
    torch.manual_seed(0)
    start = SAC(SPEC, SACConfig()).state_dict()

    def trained(backend: str, cls: type[PolicyDistillation]) -> tuple[SAC, dict[str, float]]:
        sac = SAC(SPEC, dataclasses.replace(SACConfig(), update_backend=backend))
        sac.load_state_dict(start)
        method = pd_hooks(sac, cls)
        torch.manual_seed(7)
        for step in range(3):
            stats = sac.update(batch(32, torch.full((32,), 1), seed=step), method).as_floats()
        return sac, stats

    reference, want = trained("autograd", KlAndExtraTerm)
    other, got = trained(backend, KlAndExtraTerm)
    for p, q in zip(reference.actor.parameters(), other.actor.parameters(), strict=True):
        torch.testing.assert_close(q, p, rtol=1e-4, atol=1e-5)
    # The reported term is the KL plus the other term, summed as autograd sums them ...
    assert got["method_actor_loss"] == pytest.approx(want["method_actor_loss"], rel=1e-4)
    # ... and the other term moved the actor: the KL alone trains it elsewhere.
    kl_only, _ = trained(backend, PolicyDistillation)
    assert not torch.allclose(kl_only.actor.mu.weight, other.actor.mu.weight, atol=1e-6)
    assert KlAndExtraTerm.implemented_hooks() == {"actor_kl", "actor_loss"}


def test_a_hook_a_learner_cannot_apply_is_refused_when_the_method_is_made(tmp_path):
    from ecd_robot.config import DemoConfig
    from ecd_robot.continual.methods import Finetune
    from ecd_robot.continual.registry import METHODS

    class CriticTerm(Finetune):
        name = "critic_term"

        def critic_loss(self, sac, batch):
            return None

    demo = DemoConfig(demos=1, demo_cache=str(tmp_path))
    with pytest.raises(ConfigError, match="critic_term implements critic_loss, which the bc "):
        CriticTerm.check_config(TrainConfig(sequence="push-v3", learner="bc", demo=demo))
    warm = DemoConfig(demos=1, demo_cache=str(tmp_path), bc_warm_start=5)
    with pytest.raises(ConfigError, match="the cloning steps of --bc-warm-start"):
        CriticTerm.check_config(TrainConfig(sequence="push-v3", demo=warm))
    for backend in ("autograd", "manual", "compiled"):  # every SAC backend applies every hook
        CriticTerm.check_config(TrainConfig(sac=SACConfig(update_backend=backend)))
    assert METHODS["finetune"].implemented_hooks() == frozenset()
    assert METHODS["pd"].implemented_hooks() == {"actor_kl"}
    assert METHODS["agem"].implemented_hooks() == {"actor_kl", "adjust_gradients"}


def test_manual_backend_catches_a_non_finite_loss_before_the_step():
    sac = SAC(SPEC, dataclasses.replace(SACConfig(), update_backend="manual"))
    b = batch(16, torch.zeros(16, dtype=torch.long))
    b.reward[3] = float("nan")
    weights = sac.actor.trunk[0].weight.clone()
    with pytest.raises(NonFiniteLossError):
        sac.update(b)
    torch.testing.assert_close(sac.actor.trunk[0].weight, weights, rtol=0, atol=0)


def test_auto_backend_is_compiled_where_the_method_allows_it_and_recorded(monkeypatch):
    from ecd_robot.continual.registry import check_train_config

    monkeypatch.delenv("ECD_UPDATE_BACKEND")  # the suite pins autograd (conftest)
    assert SACConfig().update_backend == "auto"
    assert check_train_config(TrainConfig()).sac.update_backend == "compiled"
    for method in ("packnet", "gpm"):  # they need autograd, and get it without a flag
        assert check_train_config(TrainConfig(method=method)).sac.update_backend == "autograd"
    explicit = TrainConfig(sac=SACConfig(update_backend="manual"))
    assert check_train_config(explicit).sac.update_backend == "manual"
    with pytest.raises(ConfigError, match="update-backend autograd"):  # asked for, not chosen
        check_train_config(TrainConfig(method="gpm", sac=SACConfig(update_backend="compiled")))
    monkeypatch.setenv("ECD_UPDATE_BACKEND", "manual")
    assert check_train_config(TrainConfig()).sac.update_backend == "manual"
    assert SAC(SPEC, SACConfig()).config.update_backend == "manual"  # a SAC built directly
    monkeypatch.setenv("ECD_UPDATE_BACKEND", "jax")
    with pytest.raises(ConfigError, match="ECD_UPDATE_BACKEND must be one of"):
        check_train_config(TrainConfig())


def test_the_compile_cache_outlives_tmp(monkeypatch, tmp_path):
    from ecd_robot.rl.manual_grad import keep_compile_cache

    # Set (empty: unset to it), not deleted: monkeypatch only undoes a delenv of a set variable,
    # and keep_compile_cache() would leave its tmp path to every later test's compilations.
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert keep_compile_cache() == str(tmp_path / "ecd" / "torchinductor")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "mine"))
    assert keep_compile_cache() == str(tmp_path / "mine")  # a user's own choice stands


def test_unknown_backend_is_a_config_error():
    cfg = TrainConfig(sequence="cw10", sac=dataclasses.replace(SACConfig(), update_backend="jax"))
    with pytest.raises(ConfigError, match="update_backend"):
        cfg.validate()


@pytest.mark.parametrize("direction", ["old_new", "new_old"])
def test_manual_kl_gradients_equal_autograd(direction):
    from ecd_robot.rl.manual_grad import kl_gradients
    from ecd_robot.rl.policy_kl import KlTerm

    torch.manual_seed(0)
    sac = SAC(SPEC, SACConfig())
    with torch.no_grad():  # some rows past log_std_max: no gradient there
        sac.actor.log_std.bias[:4] += 3.0
    g = torch.Generator().manual_seed(2)
    n = 40
    term = KlTerm(
        obs=torch.randn(n, 12, generator=g), task=torch.arange(n) % 3,
        mu_old=torch.randn(n, 4, generator=g),
        log_std_old=torch.randn(n, 4, generator=g) * 3 - 2,  # some below the -5 floor
        weight=10.0, direction=direction, log_std_floor=-5.0,
    )  # fmt: skip
    want = torch.autograd.grad(term.loss(sac.actor), sac.actor_params)
    loss, got = kl_gradients(sac, term)
    torch.testing.assert_close(loss, term.loss(sac.actor).detach(), rtol=1e-5, atol=1e-5)
    for m, w in zip(got, want, strict=True):
        # float32 sums in another order: the error scales with the tensor's largest terms
        torch.testing.assert_close(m, w, rtol=1e-4, atol=1e-6 * max(1.0, float(w.abs().max())))


def test_adam_step_is_torchs_fused_adam_step_bitwise():
    from ecd_robot.rl.optim import adam_step

    def trained(step_fn) -> list[torch.Tensor]:
        torch.manual_seed(0)
        params = [torch.nn.Parameter(torch.randn(5, 3)), torch.nn.Parameter(torch.randn(7))]
        opt = torch.optim.Adam(params, lr=1e-2, fused=True)
        for _ in range(4):  # the first step creates the state (adam_step hands it to step())
            for p in params:
                p.grad = torch.randn_like(p)
            step_fn(opt)
        return [*params, *(s for p in params for s in opt.state[p].values())]

    for mine, torchs in zip(trained(adam_step), trained(torch.optim.Adam.step), strict=True):
        torch.testing.assert_close(mine, torchs, rtol=0, atol=0)


def test_adam_step_defers_to_step_for_what_it_does_not_reproduce():
    from ecd_robot.rl.optim import adam_step

    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.Adam([p], lr=0.1, weight_decay=0.5, fused=True)
    for _ in range(2):
        p.grad = torch.zeros(3)
        adam_step(opt)
    assert (p < 1).all()  # weight decay alone moved it: step() ran, with its weight decay
