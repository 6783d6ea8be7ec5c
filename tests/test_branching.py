"""Branching from a shared first task (continual/branching.py): every method that says it
learns the first task as finetune does reaches, from a finetune trunk's first-task state, the
very state (weights, buffer, memory, RNGs, evaluations) its own run from scratch reaches."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch
from conftest import tiny_config, with_small_memories
from typer.testing import CliRunner

from ecd_robot.cli import _sweep_table, app
from ecd_robot.config import TrainConfig
from ecd_robot.continual.registry import METHODS
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import CheckpointError, ConfigError, TrainingInterrupted, UnknownNameError
from ecd_robot.experiments.sweep import _next_run, plan_sweep, run_sweep, write_sweep_record
from ecd_robot.experiments.sweep_spec import expand, parse_spec

STEPS = 300
SHARING = sorted(n for n, c in METHODS.items() if c.learns_first_task_as_finetune)


def branch_config(method: str, **overrides) -> TrainConfig:
    config = tiny_config(method=method, steps_per_task=STEPS, eval_every=STEPS,
                         eval_deterministic_episodes=0, **overrides)  # fmt: skip
    config.sac = dataclasses.replace(config.sac, start_steps=150, update_after=100)
    return with_small_memories(config)


def branched_from(resumes: list[dict]) -> str:
    (entry,) = [r for r in resumes if "branched_from" in r]
    return entry["branched_from"]


def through_first_task(trainer: Trainer) -> None:
    """Run until the first task has ended (its memory built, its checkpoint written)."""
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=STEPS)


@pytest.fixture(scope="module")
def trunk(tmp_path_factory) -> RunDir:
    config = branch_config("finetune")
    run = RunDir.create(tmp_path_factory.mktemp("trunk") / "run", config,
                        resolve_sequence(config.sequence))  # fmt: skip
    through_first_task(Trainer(config, run, keep_first_task=True))
    return run


def checkpoint_contents(run: RunDir) -> dict:
    latest = run.latest
    blob = torch.load(latest / "state.pt", weights_only=True)
    state = json.loads((latest / "trainer.json").read_text())
    for volatile in ("wall_time_s", "memory_build_s", "resumes", "keep_first_task"):
        state.pop(volatile)
    with np.load(latest / "buffer.npz") as b, np.load(latest / "method.npz") as m:
        arrays = {f"buffer.{k}": b[k] for k in b.files} | {f"method.{k}": m[k] for k in m.files}
    if "method.stats" in arrays:  # memory statistics, less how long the memory took to build
        stats = json.loads(str(arrays.pop("method.stats")))
        arrays["method.stats"] = {task: {k: v for k, v in values.items() if not k.endswith("_s")}
                                  for task, values in stats.items()}  # fmt: skip
    memories = {}
    for path in sorted((run.path / "memories").glob("*.npz")):
        with np.load(path) as data:
            memories |= {f"{path.name}.{k}": data[k] for k in data.files if k != "log"}
    evaluations = [(r["step"], r["success"], r["return"]) for r in run.read_metrics()]
    return {"sac": blob["sac"], "rng": blob["torch_rng"], "state": state, "arrays": arrays,
            "memories": memories, "evaluations": evaluations}  # fmt: skip


def assert_same(a, b, where="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), where
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert a == b, where


@pytest.mark.parametrize("method", [m for m in SHARING if m != "finetune"])
def test_a_branch_reaches_the_state_of_the_methods_own_run(tmp_path, trunk, method):
    config = branch_config(method)
    tasks = resolve_sequence(config.sequence)
    own = RunDir.create(tmp_path / "own", config, tasks)
    through_first_task(Trainer(config, own))
    branched = RunDir.create(tmp_path / "branched", config, tasks)
    trainer = Trainer.branch(trunk, config, branched)
    assert branched_from(trainer.state.resumes) == str(trunk.path)
    through_first_task(trainer)
    assert_same(checkpoint_contents(own), checkpoint_contents(branched))


def test_the_trunk_keeps_its_first_task_before_the_task_ends(trunk):
    kept = json.loads((trunk.first_task_learned / "trainer.json").read_text())
    assert (kept["task_index"], kept["task_step"]) == (0, STEPS)
    assert kept["memory_build_s"] == []  # the method's end-of-task step comes after it


def test_a_branch_is_refused_with_the_reason(tmp_path, trunk):
    tasks = resolve_sequence(branch_config("pd").sequence)

    def refusal(config: TrainConfig, source: RunDir = trunk) -> str:
        run = RunDir.create(tmp_path / f"run{len(list(tmp_path.iterdir()))}", config, tasks)
        with pytest.raises((ConfigError, CheckpointError)) as info:
            Trainer.branch(source, config, run)
        return str(info.value)

    assert "seed 3 (trunk) vs 4" in refusal(branch_config("pd", seed=4))
    assert "method perfect_memory learns the first task unlike finetune" in refusal(
        branch_config("perfect_memory")
    )
    # A run that did not keep its first task (or is still in it) has nothing to branch from.
    plain = RunDir.create(tmp_path / "plain", branch_config("finetune"), tasks)
    assert "--keep-first-task" in refusal(branch_config("pd"), plain)


def sharing_spec(methods=("finetune", "pd", "perfect_memory"), **fields):
    config = tiny_config(steps_per_task=300, eval_every=300, checkpoint_every=150,
                         eval_deterministic_episodes=0)  # fmt: skip
    config.sac = dataclasses.replace(config.sac, start_steps=100, update_after=100)
    config.replay = dataclasses.replace(config.replay, memory_size=40)
    data = config.to_dict()
    for field in ("method", "seed"):
        data.pop(field)
    grid = {"seed": [0], "method": list(methods)}
    return parse_spec({"name": "share", "base": data, "grid": grid, **fields}, "share")


def test_a_sweep_learns_each_seeds_first_task_once(tmp_path):
    s = sharing_spec(("finetune", "pd"), share_first_task="finetune", max_concurrent=2)
    out = tmp_path / "sweep"
    plans = plan_sweep(s, expand(s), out)
    trunk, pd = plans
    assert (pd.trunk, trunk.keeps_first_task) == (trunk, True)
    seen: list[dict] = []
    outcome = run_sweep(s, plans, None, on_progress=lambda rows, states: seen.append(states),
                        ray_init_kwargs={"num_cpus": 2})  # fmt: skip
    assert sorted(outcome.finished) == sorted(p.run.name for p in plans) and not outcome.failed
    assert any(states.get(pd.run.name) == "waiting for its trunk" for states in seen)
    # Submitted, the branch builds its memory before its first report: "starting", not waiting.
    assert any(states.get(pd.run.name) == "starting" for states in seen)
    branched = RunDir(pd.path)
    resumes = json.loads(branched.summary_path.read_text())["resumes"]
    assert branched_from(resumes) == str(trunk.path)

    # The first task's evaluations are the trunk's.
    def first_task(run: RunDir) -> list:
        return [(r["step"], r["return"]) for r in run.read_metrics() if r["step"] <= 300]

    assert first_task(branched) == first_task(RunDir(trunk.path))


def test_a_trunk_known_only_by_its_records_has_its_first_task_learned_again(tmp_path):
    # The trunk finished on another machine (and kept nothing): only its records are here.
    records = tmp_path / "records"
    alone = sharing_spec(("finetune",), share_first_task="finetune")
    run_sweep(alone, plan_sweep(alone, expand(alone), tmp_path / "elsewhere", records), None,
              ray_init_kwargs={"num_cpus": 2}, records=records)  # fmt: skip
    s = sharing_spec(("finetune", "pd"), share_first_task="finetune", max_concurrent=2)
    out = tmp_path / "sweep"
    trunk, pd, again = plans = plan_sweep(s, expand(s), out, records)
    assert trunk.in_records and pd.trunk is again and again.first_task_only
    assert (again.path, again.keeps_first_task) == (out / "first-tasks" / trunk.run.name, True)
    outcome = run_sweep(s, plans, None, ray_init_kwargs={"num_cpus": 2}, records=records)
    assert outcome.finished == [pd.run.name] and not (outcome.failed or outcome.interrupted)
    resumes = json.loads(RunDir(pd.path).summary_path.read_text())["resumes"]
    assert branched_from(resumes) == str(again.path)

    # The first task learned again is the trunk's to the bit: the branch's first-task
    # evaluations are the trunk's recorded ones.
    def first_task(rows: list) -> list:
        return [(r["step"], r["return"]) for r in rows if r["step"] <= 300]

    recorded = RunDir(records / trunk.run.name).read_metrics()
    assert first_task(RunDir(pd.path).read_metrics()) == first_task(recorded)
    assert not (records / again.run.name).exists()  # not one of the sweep's runs
    assert again.run.name not in json.loads((out / "sweep.json").read_text())["runs"]
    # Once kept, it is not learned a third time: a new branch of the same trunk uses it.
    more = sharing_spec(("finetune", "pd", "full"), share_first_task="finetune")
    *_, full, kept = plan_sweep(more, expand(more), out, records)
    assert (full.trunk, kept.first_task_only, kept.status) == (kept, True, "finished")
    # A sweep file without the trunk's method in its grid (Fig. 6's) finds it in the records.
    fresh = tmp_path / "fresh"
    full_only = sharing_spec(("full",), share_first_task="finetune")
    full, again = plan_sweep(full_only, expand(full_only), fresh, records)
    assert (full.trunk, again.path) == (again, fresh / "first-tasks" / trunk.run.name)


def test_a_branch_waits_for_its_trunk_and_learns_alone_if_the_trunk_keeps_nothing(tmp_path):
    s = sharing_spec(share_first_task="finetune")
    trunk, pd, perfect = plans = plan_sweep(s, expand(s), tmp_path / "sweep")
    assert perfect.trunk is None  # it learns the first task unlike finetune
    states = {p.run.name: "queued" for p in plans}
    assert _next_run([pd], states) is None  # its trunk has not learned the first task yet
    assert _next_run([pd, trunk], states) == (trunk, None)  # trunks first
    states[trunk.run.name] = "starting"  # submitted, not yet reporting: still to come
    assert _next_run([pd], states) is None
    states[trunk.run.name] = "failed"
    assert _next_run([pd], states) == (pd, None)  # it learns the first task itself


def test_branches_and_resumes_start_before_runs_that_could_start_anywhere(tmp_path):
    from ecd_robot.continual.run_dir import CHECKPOINT_FILES
    from ecd_robot.experiments.sweep import RESUME

    s = sharing_spec(share_first_task="finetune")
    trunk, pd, perfect = plan_sweep(s, expand(s), tmp_path / "sweep")
    states = {trunk.run.name: "running", pd.run.name: "queued", perfect.run.name: "queued"}
    # While the trunk learns its first task, the run that learns alone goes (no core idles).
    assert _next_run([perfect, pd], states) == (perfect, None)
    kept = RunDir(trunk.path).first_task_learned
    kept.mkdir(parents=True)
    for name in CHECKPOINT_FILES:
        (kept / name).write_bytes(b"")
    # Once the trunk has kept it, the branch goes first: its start lives only on this machine.
    assert _next_run([perfect, pd], states) == (pd, str(trunk.path))
    perfect.status = RESUME  # started, but not yet checkpointed: nothing of it to lose
    assert _next_run([perfect, pd], states) == (pd, str(trunk.path))
    RunDir(perfect.path).latest.mkdir(parents=True)  # checkpointed: it ranks with the branches
    assert _next_run([perfect, pd], states) == (perfect, None)


def test_the_sweep_tables_caption_counts_a_branchs_shared_steps_once(tmp_path):
    s = sharing_spec(share_first_task="finetune")
    trunk, pd, perfect = plans = plan_sweep(s, expand(s), tmp_path / "sweep")
    # 2 tasks x 300 steps each; pd branches, so it trains only its second task's 300.
    caption = _sweep_table(plans, {}, {}).caption
    assert caption.startswith("all runs: 0/1,500 env steps to train")
    rows = {trunk.run.name: {"global_step": 450}, pd.run.name: {"global_step": 300}}
    states = {trunk.run.name: "running", pd.run.name: "running", perfect.run.name: "finished"}
    assert _sweep_table(plans, rows, states).caption.startswith("all runs: 1,050/1,500")


def test_sharing_names_a_method():
    with pytest.raises(UnknownNameError, match="finetun"):
        expand(sharing_spec(share_first_task="finetun"))


def test_a_sweep_file_without_the_trunk_method_branches_from_runs_in_its_directory(tmp_path, trunk):
    # Another sweep file of the same sweep trained the trunk (rl2_fig6.yaml beside rl2.yaml).
    out = tmp_path / "sweep"
    base = branch_config("ecd").to_dict()
    base.pop("seed"), base["replay"].pop("memory_size")
    s = parse_spec({"name": "share", "base": base, "share_first_task": "finetune",
                    "grid": {"seed": [3, 4], "replay.memory_size": [20]}}, "share")  # fmt: skip
    write_sweep_record(s, [], out)
    shutil.copytree(trunk.path, out / "runs" / "seed=3,method=finetune")
    same_seed, other_seed = plan_sweep(s, expand(s), out)
    assert same_seed.trunk.path == out / "runs" / "seed=3,method=finetune"
    assert other_seed.trunk is None  # no finetune run of seed 4: it learns its first task
    assert _next_run([same_seed], {}) == (same_seed, str(same_seed.trunk.path))


def test_the_cli_branches_from_a_kept_first_task_and_refuses_before_writing(tmp_path, trunk):
    out = tmp_path / "pd"
    args = ["train", "--branch-from", str(trunk.path), "--method", "pd", "--memory-size", "40"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"branching from {trunk.path} at step {STEPS}" in result.output
    summary = json.loads(RunDir(out).summary_path.read_text())
    assert summary["finished"] and summary["method"] == "pd"
    assert branched_from(summary["resumes"]) == str(trunk.path)
    refused = tmp_path / "refused"
    result = CliRunner().invoke(app, [*args, "--seed", "9", "--out", str(refused)])
    assert result.exit_code != 0 and "seed 3 (trunk) vs 9" in result.output
    assert not refused.exists()
