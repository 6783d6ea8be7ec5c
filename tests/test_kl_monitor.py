"""replay.kl_monitor_every: each memory's KL logged per task; training stays exactly the same."""

import dataclasses
import json

import pytest
import torch
from conftest import tiny_config, with_small_memories

from ecd_robot.config import DemoConfig
from ecd_robot.continual.memory import TaskMemory
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import ConfigError
from ecd_robot.policy import load_policy
from ecd_robot.rl.policy_kl import per_state_kl


def run(tmp_path, name: str, monitor_every: int, **overrides):
    config = with_small_memories(tiny_config(method="pd", **overrides))
    config.replay = dataclasses.replace(config.replay, kl_monitor_every=monitor_every)
    run_dir = RunDir.create(tmp_path / name, config, resolve_sequence(config.sequence))
    Trainer(config, run_dir).run()
    rows = [json.loads(line) for line in (run_dir.path / "metrics.jsonl").read_text().splitlines()]
    return run_dir, rows


def without(row: dict, *keys: str) -> dict:
    return {k: v for k, v in row.items() if k not in keys}


@pytest.mark.parametrize(
    "learner, overrides",
    [
        ("bc", dict(steps_per_task=200, eval_every=100, checkpoint_every=100)),
        ("sac", dict(steps_per_task=500, eval_every=250, checkpoint_every=250)),
    ],
)
def test_the_monitor_logs_each_memory_and_changes_no_training(tmp_path, learner, overrides):
    demo = DemoConfig(demos=2, demo_cache=str(tmp_path / "demos"))
    extra = dict(learner=learner, demo=demo) if learner == "bc" else {}
    plain_dir, plain = run(tmp_path, "plain", 0, **overrides, **extra)
    seen_dir, seen = run(tmp_path, "seen", 10, **overrides, **extra)

    # Training is bit for bit the same: every metric and the final weights.
    keys = ("wall_time_s", "memory_build_s", "memory_kl")
    assert [without(r, *keys) for r in seen] == [without(r, *keys) for r in plain]
    a, b = load_policy(plain_dir.path / "policy.pt"), load_policy(seen_dir.path / "policy.pt")
    for x, y in zip(a.actor.state_dict().values(), b.actor.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    assert all("memory_kl" not in r for r in plain)

    # The first task's window has no memory yet; the second's rows measure the first task's.
    first = [r for r in seen if r["train_task"] == 0]
    second = [r for r in seen if r["train_task"] == 1]
    assert all(r["memory_kl"] == {} for r in first)
    task0 = resolve_sequence(tiny_config().sequence)[0]
    logged = [r["memory_kl"][task0] for r in second]
    assert logged and all(
        v["checks"] > 0 and 0 <= v["mean"] <= v["max"] <= v["state_max"] for v in logged
    )

    # The last value is the KL the term would give the final head on the memory's states.
    memory = TaskMemory.load(next((seen_dir.path / "memories").glob("task-00-*.npz")))
    n = min(1000, len(memory))
    obs = torch.as_tensor(memory.obs[:n], dtype=torch.float32)
    with torch.no_grad():
        want = per_state_kl(
            b.actor, obs, torch.zeros(n, dtype=torch.long),
            torch.as_tensor(memory.mu_old[:n]), torch.as_tensor(memory.log_std_old[:n]),
        ).mean()  # fmt: skip
    if learner == "bc":  # one update a step: the last check (step 400) follows the last update
        assert logged[-1]["last"] == pytest.approx(float(want), rel=1e-5, abs=1e-7)


def test_monitor_settings_are_checked():
    config = tiny_config()
    config.replay = dataclasses.replace(config.replay, kl_monitor_every=-1)
    with pytest.raises(ConfigError, match="kl_monitor_every"):
        config.validate()
    config.replay = dataclasses.replace(config.replay, kl_monitor_every=5, kl_monitor_states=0)
    with pytest.raises(ConfigError, match="kl_monitor_states"):
        config.validate()
