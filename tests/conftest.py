"""Shared fixtures: tiny configurations that exercise the real code paths in seconds."""

from __future__ import annotations

import dataclasses
import os
import time

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
# The suite's many short trainings run with autograd: "auto" would compile (seconds per
# process and network shape) for a few hundred updates. The compiled backend and the "auto"
# choice itself have their own tests (test_manual_grad).
os.environ["ECD_UPDATE_BACKEND"] = "autograd"

from ecd_robot.config import SACConfig, TrainConfig
from ecd_robot.control.safety import SafetyConfig

# For the real-time tests against the UR controller emulator that are not about the watchdogs:
# a loaded 2-core machine can pause the test process for more than the stack's 50 ms loop
# watchdog and the script's 1/20 s (seen beside two trainings); their own tests keep the real
# values.
PATIENT_SAFETY = SafetyConfig(watchdog_timeout=0.5)
PATIENT_WATCHDOG_HZ = 5.0


def wait_for(predicate, timeout: float = 3.0) -> None:
    """Poll `predicate` until it holds; fail the test if it has not within `timeout` s (a bound
    on a wait for another thread or process, not a timing figure)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "the condition never came"
        time.sleep(0.02)


def tiny_config(**overrides) -> TrainConfig:
    """Two real Meta-World tasks, small networks, frequent evaluation and checkpoints."""
    sac = SACConfig(
        hidden_size=32, start_steps=300, update_after=200, update_every=50, batch_size=32
    )
    base = dict(
        sequence="window-close-v3,faucet-close-v3",
        steps_per_task=1000,
        seed=3,
        eval_every=400,
        eval_episodes=1,
        eval_deterministic_episodes=1,
        eval_workers=0,
        checkpoint_every=400,
        perfect_memory_batch_size=32,
        sac=sac,
    )
    base.update(overrides)
    return TrainConfig(**base)


def with_small_memories(config: TrainConfig) -> TrainConfig:
    """Every method's memory and its build sized for seconds (in place; returns the config)."""
    config.replay = dataclasses.replace(
        config.replay, memory_size=40, agem_memory_size=60, herding_pool=200,
        distill_iterations=4, state_pool=20, clonex_probe_episodes=1,
    )  # fmt: skip
    config.reg = dataclasses.replace(config.reg, fisher_batches=1, fisher_batch_size=32)
    return config


@pytest.fixture
def tiny() -> TrainConfig:
    return tiny_config()


def record_scripted_episode(directory, max_steps: int, seed: int):
    """One scripted push-v3 episode through the whole simulated pipeline, recorded to MCAP in
    `directory`; returns (its recording's path, the EpisodeResult)."""
    from ecd_robot.deploy.policies import scripted_policy
    from ecd_robot.deploy.sim import SimDeployment

    deployment = SimDeployment(
        "push-v3", scripted_policy("push-v3"), max_steps=max_steps, record_dir=directory,
        policy_info={"policy": "scripted"},
    )  # fmt: skip
    try:
        result = deployment.run_episode(seed=seed)
    finally:
        deployment.close()
    return deployment.recording_path(seed), result
