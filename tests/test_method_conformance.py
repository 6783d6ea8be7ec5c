"""The method conformance checks: every registered method, on the behaviour-cloning learner
(real Meta-World tasks, scripted demonstrations), trains two tasks, accounts for what it keeps,
survives a checkpoint round trip of its state, and resumes to bit-identical weights.

Mechanism tests live with each family (test_replay_methods, test_regularizers,
test_weight_protection); this suite holds every method to the plug-in contract."""

import numpy as np
import pytest
import torch
from conftest import tiny_config, with_small_memories

from ecd_robot.config import DemoConfig, TrainConfig
from ecd_robot.continual.methods import ContinualMethod
from ecd_robot.continual.registry import METHODS, check_train_config
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError, TrainingInterrupted
from ecd_robot.rl.bc import CLONING_HOOKS
from ecd_robot.rl.hooks import HOOKS
from ecd_robot.rl.sac import BACKEND_HOOKS


def conformance_config(tmp_path, method: str) -> TrainConfig:
    config = tiny_config(
        method=method, learner="bc", steps_per_task=200, eval_every=100, checkpoint_every=50,
        demo=DemoConfig(demos=2, demo_cache=str(tmp_path / "demos")),
    )  # fmt: skip
    return with_small_memories(config)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_keeps_the_plugin_contract(tmp_path, name):
    method_class = METHODS[name]
    assert method_class.name == name and issubclass(method_class, ContinualMethod)
    # The update hooks it implements are ones every learner applies (none is left out).
    assert method_class.implemented_hooks() <= set(HOOKS)
    assert method_class.implemented_hooks() <= CLONING_HOOKS | {"critic_loss"}
    assert all(method_class.implemented_hooks() <= hooks for hooks in BACKEND_HOOKS.values())

    config = conformance_config(tmp_path, name)
    check_train_config(config)
    tasks = resolve_sequence(config.sequence)
    whole = RunDir.create(tmp_path / "whole", config, tasks)
    trainer = Trainer(config, whole)
    summary = trainer.run()
    assert summary["finished"]
    kept = summary["buffer_size_per_task"]
    # It says what it keeps of every finished task, as a count of transitions.
    assert len(kept) == 2 and all(isinstance(k, int) and k >= 0 for k in kept)
    assert all(isinstance(v, dict) for v in summary["memory_stats"].values())

    # Its state survives the checkpoint format (numpy arrays only, loaded without pickle).
    np.savez(tmp_path / "state.npz", **trainer.method.state_arrays())
    with np.load(tmp_path / "state.npz", allow_pickle=False) as saved:
        again = method_class(config, 2)
        again.load_state_arrays(dict(saved))
    assert again.buffer_size_per_task() == trainer.method.buffer_size_per_task()

    cut = RunDir.create(tmp_path / "cut", config, tasks)
    with pytest.raises(TrainingInterrupted):
        Trainer(config, cut).run(stop_after_step=250)  # mid task 1, after task 0's memory
    Trainer.resume(cut).run()
    a = torch.load(whole.policy_path, weights_only=True)["actor"]
    b = torch.load(cut.policy_path, weights_only=True)["actor"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_answers_a_config_with_a_clear_error_or_runs_it(name):
    """On every learner and backend: either the config is accepted or a ConfigError names the
    reason, before any work; never another exception."""
    for learner in ("sac", "bc"):
        for backend in ("autograd", "manual"):
            config = tiny_config(method=name, learner=learner)
            config.sac.update_backend = backend
            if learner == "bc":
                config.demo = DemoConfig(demos=2, demo_cache="/nonexistent-cache-not-read")
            try:
                check_train_config(config)
            except ConfigError as exc:
                assert str(exc) and "\n" not in str(exc)
