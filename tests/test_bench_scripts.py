"""The bench scripts stay runnable as the library changes under them (CI never runs the benches
themselves): every script imports, and the episode tracer, the tool the deploy-sim failures
are traced with, traces a real episode."""

import json
import os
import subprocess
import sys
from pathlib import Path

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
