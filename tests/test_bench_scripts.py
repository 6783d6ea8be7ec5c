"""The bench scripts stay runnable as the library changes under them (CI never runs the benches
themselves): every script imports, and the episode tracer, the tool the deploy-sim failures
are traced with, traces a real episode."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "bench"


def _run(code_or_args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl"}
    result = subprocess.run(
        [sys.executable, *code_or_args], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip
    assert result.returncode == 0, f"{code_or_args}\n{result.stdout}\n{result.stderr[-3000:]}"
    return result


def test_every_bench_script_imports():
    scripts = sorted(BENCH.glob("*.py"))
    assert len(scripts) >= 10
    # One process: each module's top level runs (imports, constants), main() does not. The
    # bench directory is on the path, as when a script runs (some import their siblings).
    code = (
        "import importlib.util, pathlib, sys\n"
        "sys.path.insert(0, sys.argv[1])\n"
        "for path in map(pathlib.Path, sys.argv[2:]):\n"
        "    spec = importlib.util.spec_from_file_location('bench_' + path.stem, path)\n"
        "    spec.loader.exec_module(importlib.util.module_from_spec(spec))\n"
        "    print('ok', path.name)\n"
    )
    result = _run(["-c", code, str(BENCH), *map(str, scripts)])
    assert result.stdout.count("ok ") == len(scripts)


def test_the_episode_tracer_traces_a_scripted_push_episode():
    result = _run([str(BENCH / "trace_episode.py"), "--task", "push-v3", "--seeds", "0"])
    rows = [json.loads(line) for line in result.stdout.splitlines()]
    steps, end = rows[:-1], rows[-1]
    assert end["seed"] == 0 and end["steps"] == len(steps) > 10
    assert end["success"] and end["ended_by"] == "success"
    # Each step: what was seen and the truth beside what the policy was given and did.
    assert {"seen", "truth", "hand", "obj", "action", "peak_force_n"} <= set(steps[0])
    assert max(step["peak_force_n"] for step in steps) > 0  # the fingers touched the puck


@pytest.fixture(scope="module")
def tiny_pd_run(tmp_path_factory) -> Path:
    """A finished two-task pd run that kept its first task (its buffer and checkpoints)."""
    from conftest import tiny_config, with_small_memories

    from ecd_robot.continual.run_dir import RunDir
    from ecd_robot.continual.trainer import Trainer
    from ecd_robot.envs import resolve_sequence

    config = with_small_memories(tiny_config(method="pd", eval_every=1000))
    config.eval_deterministic_episodes = 0
    run = RunDir.create(tmp_path_factory.mktemp("bench") / "pd", config,
                        resolve_sequence(config.sequence))  # fmt: skip
    Trainer(config, run, keep_first_task=True).run()
    return run.path


def test_the_memory_overlap_measure_finds_a_random_memory_on_its_tasks_states(tiny_pd_run):
    run = tiny_pd_run
    result = _run([str(BENCH / "memory_overlap.py"), str(run), "--held-out-episodes", "1"])
    (row,) = [json.loads(line) for line in result.stdout.splitlines()]
    assert (row["method"], row["memory"], row["task1_states"]) == ("pd", 40, 1000)
    assert row["task0_states"] == 500  # the first task's two episodes, less one held out
    # pd keeps real states of the first task: those not held out are their own nearest state.
    assert row["to_task0"]["memory"]["p10"] == 0.0
    assert row["to_task0"]["held_out"]["median"] > 0.0
    assert 0.0 <= row["memory_near_task1"] <= 1.0


def test_the_head_drift_measure_compares_the_old_head_with_the_final_one(tiny_pd_run):
    result = _run([str(BENCH / "head_drift.py"), str(tiny_pd_run)])
    (task0, summary) = [json.loads(line) for line in result.stdout.splitlines()]
    assert task0["task"] == "window-close-v3" and task0["index"] == 0
    # The memory's stored old Gaussians are the end-of-task policy's, to the last bit.
    assert task0["stored_mu_max_error"] == 0.0
    assert task0["memory"]["states"] == 40
    assert task0["real"]["states"] == 1000  # the first task's kept buffer, all of it
    # The second task trained the shared trunk: head 0 moved, on real and memory states alike.
    assert task0["real"]["kl_mean"] > 0.0 and task0["memory"]["kl_mean"] > 0.0
    assert summary["method"] == "pd" and summary["kl_real_mean"] == task0["real"]["kl_mean"]


def test_the_memory_distance_frechet_is_zero_for_one_set_and_sees_a_shift():
    import importlib.util

    import numpy as np

    sys.path.insert(0, str(BENCH))
    spec = importlib.util.spec_from_file_location(
        "bench_memory_distance", BENCH / "memory_distance.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    states = np.random.default_rng(0).normal(size=(2000, 12)) * np.linspace(0.1, 2.0, 12)
    assert abs(module.frechet(states, states)) < 1e-8
    shift = np.zeros(12)
    shift[3] = 0.5
    assert np.isclose(module.frechet(states + shift, states), 0.25, atol=1e-8)
    # Scaled by 2: the means differ by the mean, and tr(4S + S - 2 * 2S) = tr S.
    expected = (states.mean(axis=0) ** 2).sum() + np.var(states, axis=0, ddof=1).sum()
    assert np.isclose(module.frechet(2.0 * states, states), expected, rtol=1e-6)
