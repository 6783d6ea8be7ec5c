import numpy as np
import pytest
import torch
from conftest import tiny_config

from ecd_robot.config import SACConfig
from ecd_robot.continual.memory import MemoryBank, TaskMemory
from ecd_robot.continual.registry import check_train_config
from ecd_robot.continual.replay_methods import AGEM
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.distill.selection import herding, k_center_greedy, random_subset
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import CheckpointError, ConfigError, TrainingInterrupted
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec
from ecd_robot.rl.policy_kl import gaussian_kl, per_state_kl
from ecd_robot.rl.sac import SAC


def test_gaussian_kl_matches_torch_and_monte_carlo():
    g = torch.Generator().manual_seed(0)
    mu_p, mu_q = torch.randn(6, 4, generator=g), torch.randn(6, 4, generator=g)
    ls_p, ls_q = torch.randn(6, 4, generator=g) * 0.5, torch.randn(6, 4, generator=g) * 0.5
    ours = gaussian_kl(mu_p, ls_p, mu_q, ls_q)
    p = torch.distributions.Normal(mu_p, ls_p.exp())
    q = torch.distributions.Normal(mu_q, ls_q.exp())
    torch.testing.assert_close(ours, torch.distributions.kl_divergence(p, q).sum(-1))
    x = p.sample((200_000,))
    monte_carlo = (p.log_prob(x) - q.log_prob(x)).sum(-1).mean(0)
    torch.testing.assert_close(ours, monte_carlo, atol=0.05, rtol=0.02)
    assert torch.allclose(gaussian_kl(mu_p, ls_p, mu_p, ls_p), torch.zeros(6), atol=1e-6)


def distillation_loss(*args, **kwargs) -> torch.Tensor:
    """The KL term before its weight: the mean per-state KL."""
    return per_state_kl(*args, **kwargs).mean()


def test_distillation_loss_directions_and_floor():
    torch.manual_seed(0)
    actor = MultiHeadActor(NetworkSpec(12, 4, 2, hidden_size=16))
    obs, task = torch.randn(32, 12), torch.randint(0, 2, (32,))
    with torch.no_grad():
        mu, log_std = actor(obs, task)
    same = distillation_loss(actor, obs, task, mu, log_std)
    assert float(same.detach()) == pytest.approx(0.0, abs=1e-5)
    mu_old = mu + 0.3
    a = distillation_loss(actor, obs, task, mu_old, log_std, "old_new")
    b = distillation_loss(actor, obs, task, mu_old, log_std, "new_old")
    assert float(a.detach()) > 0 and float(b.detach()) > 0
    tiny_sigma = torch.full_like(log_std, -20.0)
    floored = distillation_loss(actor, obs, task, mu_old, tiny_sigma, "new_old", log_std_floor=-5)
    assert torch.isfinite(floored) and float(floored.detach()) < 1e9
    with pytest.raises(ValueError):
        distillation_loss(actor, obs, task, mu_old, log_std, "sideways")


def test_selection_rules():
    rng = np.random.default_rng(0)
    idx = random_subset(100, 10, rng)
    assert len(set(idx.tolist())) == 10 and idx.max() < 100
    # Three tight clusters: k-center with k=3 takes one point from each.
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    points = np.concatenate([c + rng.normal(scale=0.1, size=(50, 2)) for c in centres])
    picked = k_center_greedy(points, 3, rng)
    assert sorted((picked // 50).tolist()) == [0, 1, 2]
    # Herding's running mean tracks the data mean better than a random subset of equal size.
    data = rng.normal(size=(2000, 8)) * np.arange(1, 9)
    herd_err = np.linalg.norm(data[herding(data, 20)].mean(0) - data.mean(0))
    rand_err = np.linalg.norm(data[random_subset(2000, 20, rng)].mean(0) - data.mean(0))
    assert herd_err < 0.2 * rand_err
    from ecd_robot.distill.selection import select_memory

    for rule in ("random", "herding", "kcenter"):
        assert len(set(select_memory(rule, data, data[:, :4], 20, rng).tolist())) == 20
    with pytest.raises(ConfigError, match="valid: random"):
        select_memory("magic", data, data[:, :4], 20, rng)
    with pytest.raises(ConfigError, match="only 5"):
        random_subset(5, 10, rng)
    with pytest.raises(ConfigError, match="empty"):
        k_center_greedy(np.zeros((0, 2)), 1, rng)


def memory(index=0, name="window-close-v3", n=7) -> TaskMemory:
    rng = np.random.default_rng(index)
    return TaskMemory(
        task_index=index,
        task_name=name,
        obs=rng.normal(size=(n, 12)).astype(np.float32),
        action=rng.uniform(-1, 1, (n, 4)).astype(np.float32),
        next_obs=rng.normal(size=(n, 12)).astype(np.float32),
        reward=rng.normal(size=n).astype(np.float32),
        done=np.zeros(n, np.float32),
        mu_old=rng.normal(size=(n, 4)).astype(np.float32),
        log_std_old=rng.normal(size=(n, 4)).astype(np.float32),
    )


def test_memory_save_load_and_sequence_check(tmp_path):
    m = memory()
    m.save(tmp_path / "m.npz")
    back = TaskMemory.load(tmp_path / "m.npz", tasks=("window-close-v3", "push-v3"))
    np.testing.assert_array_equal(back.obs, m.obs)
    assert back.task_name == "window-close-v3" and len(back) == 7
    with pytest.raises(CheckpointError, match="not in this run's sequence"):
        TaskMemory.load(tmp_path / "m.npz", tasks=("push-v3",))
    (tmp_path / "bad.npz").write_bytes(b"junk")
    with pytest.raises(CheckpointError, match=r"bad\.npz"):
        TaskMemory.load(tmp_path / "bad.npz")
    bank = MemoryBank()
    bank.add(m)
    bank.add(memory(1, "push-v3", 5))
    other = MemoryBank()
    other.load_state_arrays(bank.state_arrays())
    assert len(other) == 12 and [x.task_name for x in other.memories] == [
        "window-close-v3",
        "push-v3",
    ]
    rows = other.sample(np.random.default_rng(0), 64, torch.device("cpu"))
    assert set(rows["task"].tolist()) == {0, 1}


def test_agem_projection_removes_interference():
    torch.manual_seed(0)
    config = tiny_config(method="agem")
    method = AGEM(config, 2)
    method.bank.add(memory(0, "window-close-v3", 64))
    method._rng = np.random.default_rng(0)
    sac = SAC(NetworkSpec(12, 4, 2, hidden_size=16), SACConfig())
    params = [*sac.actor_params, *sac.critic_params]
    ref_batch = method.bank.sample_batch(np.random.default_rng(0), 128, sac.device)
    torch.manual_seed(1)
    critic_loss, actor_loss, _ = sac.sac_losses(ref_batch)
    ref = [
        *torch.autograd.grad(actor_loss, sac.actor_params),
        *torch.autograd.grad(critic_loss, sac.critic_params),
    ]
    for p, g in zip(params, ref, strict=True):  # a gradient exactly opposed to the memory's
        p.grad = -g.clone()
    method._rng = np.random.default_rng(0)  # the same reference batch
    torch.manual_seed(1)
    method.adjust_gradients(sac, ref_batch)
    assert method.projections == 1
    norm = sum(float(p.grad.square().sum()) for p in params)
    assert norm < 1e-3  # -g projected onto the half-space g . g_ref >= 0 is ~0


@pytest.mark.parametrize(
    "name",
    ["pd", "pd_krr", "ecd", "full", "coreset", "icarl", "agem", "clonex", "mtt", "ofss"],
)
def test_each_method_trains_two_tasks_end_to_end(tmp_path, name):
    config = tiny_config(method=name)
    config.replay.memory_size = 50
    config.replay.agem_memory_size = 80
    config.replay.herding_pool = 300
    config.replay.distill_iterations = 10
    config.replay.state_pool = 30
    run = RunDir.create(tmp_path / name, config, resolve_sequence(config.sequence))
    summary = Trainer(config, run).run()
    expected = {"full": 1000, "agem": 80}.get(name, 50)
    assert summary["buffer_size_per_task"] == [expected, expected]
    saved = TaskMemory.load(
        run.memory_path(0, "window-close-v3"), resolve_sequence(config.sequence)
    )
    assert len(saved) == expected and saved.mu_old.shape == (expected, 4)
    rows = run.read_metrics()
    assert rows[-1]["kept_per_task"] == [expected, None]  # task 1's memory comes after its eval
    if name in ("pd", "pd_krr", "ecd", "full", "coreset", "clonex", "mtt", "ofss"):
        assert "method_actor_loss" in rows[-1]["train"]  # the KL (clonex: cloning) term ran
    if name in ("mtt", "ofss"):
        stats = summary["memory_stats"]["0"]
        assert stats["val_mse_final"] <= stats["val_mse_initial"]  # the best set is kept
        assert np.isfinite(saved.next_obs).all()  # completed into tuples in the env
    if name in ("pd_krr", "ecd"):
        stats = summary["memory_stats"]["0"]
        assert stats["krr_final"] <= stats["krr_initial"]
        assert 0 <= stats["fallbacks"] <= 50 and stats["realisation_error_median_m"] < 0.1
        # the memory holds realised states and their real successors, not raw distilled ones
        assert np.isfinite(saved.next_obs).all() and np.abs(saved.obs - saved.next_obs).max() > 0


def test_memory_larger_than_a_task_is_refused_up_front():
    config = tiny_config(method="pd")
    config.replay.memory_size = 5000
    with pytest.raises(ConfigError, match="memory-size"):
        check_train_config(config)


def test_distilled_methods_need_the_12d_layout():
    with pytest.raises(ConfigError, match="cw12"):
        check_train_config(tiny_config(method="ecd", obs_layout="full39"))


def test_each_method_checks_what_it_needs_of_the_config():
    from ecd_robot.continual.registry import make_method
    from ecd_robot.errors import UnknownNameError

    # The method's name first, before any field, as TrainConfig.validate once checked it.
    unknown = "no_such_method"
    with pytest.raises(UnknownNameError, match=f"unknown method '{unknown}'; valid methods: agem"):
        check_train_config(tiny_config(method=unknown, steps_per_task=-1))
    tiny_config(method=unknown).validate()  # the config's own check knows fields, not methods
    # A-GEM keeps agem_memory_size (10,000), more than a 1000-step task: refused when made too.
    with pytest.raises(ConfigError, match="method agem keeps 10000 transitions per task"):
        make_method(tiny_config(method="agem"), 2)
    full = tiny_config(method="full")
    full.replay.memory_size = 5000  # full keeps every transition: no memory size to check
    check_train_config(full)
    assert type(make_method(full, 2)).name == "full"


def test_pd_resume_reaches_the_same_result(tmp_path):
    # One evaluation per task: the rows after the resume still test the evaluation's indices,
    # and the evaluations (2 tasks x 2 episodes x 500 steps each) were most of this test's time.
    config = tiny_config(method="pd", eval_every=1000)
    config.replay.memory_size = 50
    run_a = RunDir.create(tmp_path / "a", config, resolve_sequence(config.sequence))
    Trainer(config, run_a).run()
    run_b = RunDir.create(tmp_path / "b", config, resolve_sequence(config.sequence))
    with pytest.raises(TrainingInterrupted):
        Trainer(config, run_b).run(stop_after_step=1400)  # mid task 1, memory of task 0 held
    Trainer.resume(run_b).run()
    assert [r["success"] for r in run_a.read_metrics()] == [
        r["success"] for r in run_b.read_metrics()
    ]
    a = torch.load(run_a.policy_path, weights_only=True)["actor"]
    b = torch.load(run_b.policy_path, weights_only=True)["actor"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)


def test_clonex_clones_the_old_outputs_by_squared_error():
    from ecd_robot.continual.replay_methods import ClonEx

    config = tiny_config(method="clonex")
    method = ClonEx(config, 2)
    torch.manual_seed(0)
    sac = SAC(NetworkSpec(12, 4, 2, hidden_size=16, hidden_layers=2), SACConfig())
    obs = torch.randn(30, 12)
    with torch.no_grad():
        mu, log_std = sac.actor(obs, torch.zeros(30, dtype=torch.long))
    method.bank.add(TaskMemory(0, "window-close-v3", obs.numpy(), np.zeros((30, 4), np.float32),
                               obs.numpy(), np.zeros(30, np.float32), np.zeros(30, np.float32),
                               (mu + 0.5).numpy(), (log_std - 0.25).numpy()))  # fmt: skip
    method._rng = np.random.default_rng(0)
    loss = method.actor_loss(sac, None)
    # Every row's error is 4 x 0.5^2 + 4 x 0.25^2, whatever the old sigma: no precision weight.
    torch.testing.assert_close(
        loss, torch.tensor(config.replay.kl_weight * (4 * 0.25 + 4 * 0.0625))
    )


def test_clonex_explores_a_new_task_with_the_best_earlier_head(tmp_path, monkeypatch):
    from ecd_robot.continual import replay_methods
    from ecd_robot.continual.evaluation import TaskResult

    def scored(spec, state, job):  # head 0 succeeds more on every probe
        success = 1.0 if job.task_index == 0 else 0.0
        return TaskResult(job.task_index, job.task_name, float("nan"), success, 0.0)

    monkeypatch.setattr("ecd_robot.continual.evaluation.run_job", scored)
    config = tiny_config(method="clonex", sequence="window-close-v3,faucet-close-v3,push-v3")
    config.replay.memory_size, config.steps_per_task = 50, 600
    run = RunDir.create(tmp_path / "c", config, resolve_sequence(config.sequence))
    trainer = Trainer(config, run)
    heads = []
    act = trainer.sac.act
    monkeypatch.setattr(
        trainer.sac, "act", lambda obs, task, **kw: heads.append(task) or act(obs, task, **kw)
    )
    trainer.run()
    start, steps = config.sac.start_steps, config.steps_per_task
    # sac.act calls, in order: task 0 acts with its own head after its uniform start; tasks 1
    # and 2 explore with head 0 (the probes' best) for start_steps, then act with their own.
    own = steps - start
    assert heads[:own] == [0] * own
    assert heads[own : own + start] == [0] * start  # task 1 explores with head 0
    assert heads[own + start : own + steps] == [1] * own
    assert heads[own + steps : own + steps + start] == [0] * start  # task 2 too, not head 1
    assert heads[own + steps + start :] == [2] * own
    ranked = replay_methods.best_earlier_head(trainer._context(2), episodes=1)
    assert ranked == 0
