"""Starting a run from a trained policy (`--init-policy`, issue 20): the trunk and each task's
own head (or its twin's on the other robot) carry over exactly; everything that would change
what the weights mean is refused before training; a resumed run keeps its own weights."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from conftest import tiny_config

from ecd_robot.continual.init_policy import initial_actor_state, source_heads
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError, TrainingInterrupted
from ecd_robot.policy import PolicyMeta, identity_normalisation, save_policy
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

SOURCE_TASKS = ("hammer-v3", "push-v3", "window-close-v3")


def _spec(num_tasks: int, **changes) -> NetworkSpec:
    return NetworkSpec(obs_dim=12, action_dim=4, num_tasks=num_tasks, hidden_size=32, **changes)


def _trained_actor(seed: int = 0) -> MultiHeadActor:
    torch.manual_seed(seed)
    actor = MultiHeadActor(_spec(len(SOURCE_TASKS)))
    with torch.no_grad():  # weights no fresh network has, so a copy is recognisable
        for p in actor.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    return actor


def _head_parameters(actor: MultiHeadActor, head: int) -> list[torch.Tensor]:
    """The trunk and one task's rows of the output layers: what the new run must copy exactly."""
    rows = slice(head * actor.spec.action_dim, (head + 1) * actor.spec.action_dim)
    layers = (actor.mu, actor.log_std)
    return [*actor.trunk.parameters()] + [t[rows] for layer in layers for t in layer.parameters()]


def _same_head(new: MultiHeadActor, new_head: int, old: MultiHeadActor, old_head: int) -> bool:
    """Bit-equal weights and equal outputs. The outputs are compared to float rounding only: a
    GEMM over 2 heads' columns may round differently from one over 3 heads' (BLAS picks kernels
    by width), so bit-equal outputs depend on the machine."""
    weights = zip(_head_parameters(new, new_head), _head_parameters(old, old_head), strict=True)
    exact = all(torch.equal(a, b) for a, b in weights)
    return exact and torch.allclose(_outputs(new, new_head), _outputs(old, old_head),
                                    rtol=0, atol=1e-5)  # fmt: skip


def _outputs(actor: MultiHeadActor, head: int) -> torch.Tensor:
    obs = torch.linspace(-1, 1, 5 * 12).reshape(5, 12)
    mu, log_std = actor(obs, torch.full((5,), head))
    return torch.cat([mu, log_std], dim=1)


def test_heads_come_from_the_same_task_else_its_twin_and_missing_ones_are_refused():
    policy = ("push-v3", "ur5e:hammer-v3", "hammer-v3")
    assert source_heads(policy, ("ur5e:push-v3", "hammer-v3", "ur5e:hammer-v3")) == [0, 2, 1]
    with pytest.raises(ConfigError, match=r"no head for reach-v3.*its tasks: push-v3"):
        source_heads(policy, ("push-v3", "reach-v3"))


def test_the_new_run_computes_exactly_what_the_policy_computed_for_its_tasks():
    actor = _trained_actor()
    tasks = ("ur5e:window-close-v3", "push-v3")
    spec = _spec(len(tasks))
    state = initial_actor_state(actor, SOURCE_TASKS, "cw12", tasks, "cw12", spec)
    new = MultiHeadActor(spec)
    new.load_state_dict(state)
    assert _same_head(new, 0, actor, 2)
    assert _same_head(new, 1, actor, 1)
    assert not _same_head(new, 0, actor, 1)  # the check tells heads apart


def test_another_layout_network_or_a_packnet_policy_is_refused_with_what_differs():
    actor = _trained_actor()
    tasks = ("push-v3",)
    with pytest.raises(ConfigError, match="cw12 layout; this run uses full39"):
        initial_actor_state(actor, SOURCE_TASKS, "cw12", tasks, "full39", _spec(1))
    with pytest.raises(ConfigError, match=r"leaky_slope 0.2 .*give --leaky-slope 0.2"):
        initial_actor_state(actor, SOURCE_TASKS, "cw12", tasks, "cw12", _spec(1, leaky_slope=0.1))
    with pytest.raises(ConfigError, match=r"hidden_size 32 .*--hidden-size 32"):
        initial_actor_state(actor, SOURCE_TASKS, "cw12", tasks, "cw12",
                            dataclasses.replace(_spec(1), hidden_size=64))  # fmt: skip
    shifted = _spec(1, obs_shift=(0.0,) * 12, obs_scale=(1.0,) * 12)
    with pytest.raises(ConfigError, match="input normalisation"):
        initial_actor_state(actor, SOURCE_TASKS, "cw12", tasks, "cw12", shifted)
    torch.manual_seed(0)
    packnet = MultiHeadActor(_spec(3, weight_owners=True))
    with pytest.raises(ConfigError, match="PackNet"):
        initial_actor_state(packnet, SOURCE_TASKS, "cw12", tasks, "cw12", _spec(1))


def _save(tmp_path, actor: MultiHeadActor):
    mean, std = identity_normalisation(12)
    path = tmp_path / "source" / "policy.pt"
    save_policy(path, actor, PolicyMeta(SOURCE_TASKS, "cw12", actor.spec, mean, std))
    return path


def test_a_run_starts_from_the_policy_and_its_resume_keeps_its_own_weights(tmp_path):
    actor = _trained_actor()
    source = _save(tmp_path, actor)
    config = tiny_config(init_policy=str(source), sequence="window-close-v3,hammer-v3",
                         steps_per_task=500)  # fmt: skip
    run = RunDir.create(tmp_path / "run", config, resolve_sequence(config.sequence))
    trainer = Trainer(config, run)
    assert _same_head(trainer.sac.actor, 0, actor, 2)
    assert _same_head(trainer.sac.actor, 1, actor, 0)
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=600)
    trained = _outputs(Trainer.resume(run).sac.actor, 0)
    assert not torch.allclose(trained, _outputs(actor, 2), atol=1e-3)  # it trained on from there
    source.unlink()  # a resumed run never needs the policy it started from again
    resumed = Trainer.resume(run)
    assert torch.equal(_outputs(resumed.sac.actor, 0), trained)


def test_a_bad_init_policy_leaves_no_run_directory(tmp_path):
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, [
        "train", "--sequence", "reach-v3", "--init-policy", str(_save(tmp_path, _trained_actor())),
        "--hidden-size", "32", "--out", str(out),
    ])  # fmt: skip
    assert result.exit_code != 0 and "no head for reach-v3" in result.output
    assert not out.exists()
