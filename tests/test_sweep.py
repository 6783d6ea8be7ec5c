"""Sweeps: expansion of the grid, resume planning, a tiny sweep on a real local Ray instance."""

import dataclasses
import json
import socket
from pathlib import Path

import pytest
from conftest import tiny_config
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.config import TrainConfig, apply_overrides
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import CW10, resolve_sequence
from ecd_robot.errors import ConfigError, RunDirectoryError, TrainingInterrupted
from ecd_robot.experiments.sweep import (
    FINISHED,
    NEW,
    RECORD_FILES,
    RESUME,
    check_address,
    plan_sweep,
    run_sweep,
    sync_records,
    write_sweep_record,
)
from ecd_robot.experiments.sweep_spec import expand, load_spec, parse_spec, spec_from_flags

BASE = {"sequence": "window-close-v3", "steps_per_task": 2000, "sac": {"start_steps": 100}}


def spec(**fields):
    return parse_spec({"base": BASE, **fields}, "test")


def test_grid_is_the_cartesian_product_in_file_order():
    runs = expand(spec(grid={"method": ["finetune", "pd"], "seed": [0, 1, 2]}))
    assert [r.name for r in runs] == [
        "method=finetune,seed=0", "method=finetune,seed=1", "method=finetune,seed=2",
        "method=pd,seed=0", "method=pd,seed=1", "method=pd,seed=2",
    ]  # fmt: skip
    assert runs[4].values == {"method": "pd", "seed": 1}
    assert (runs[4].config.method, runs[4].config.seed) == ("pd", 1)
    # The base reaches every run, nested sections included.
    assert {r.config.steps_per_task for r in runs} == {2000}
    assert {r.config.sac.start_steps for r in runs} == {100}


def test_grid_keys_are_leaf_or_dotted_names():
    runs = expand(spec(grid={"memory_size": [100, 500], "replay.frechet_weight": [0.1, 10.0]}))
    assert [(r.config.replay.memory_size, r.config.replay.frechet_weight) for r in runs] == [
        (100, 0.1), (100, 10.0), (500, 0.1), (500, 10.0),
    ]  # fmt: skip
    assert runs[0].name == "memory_size=100,frechet_weight=0.1"
    # Characters a directory name should not carry become '-'.
    no_sequence = {k: v for k, v in BASE.items() if k != "sequence"}
    seq = expand(parse_spec({"base": no_sequence, "grid": {"sequence": ["single:push-v3"]}}, "t"))
    assert seq[0].name == "sequence=single-push-v3"
    assert seq[0].config.sequence == "single:push-v3"


@pytest.mark.parametrize(
    ("data", "fragment"),
    [
        ({"grdi": {"seed": [0]}}, "unknown sweep field(s): grdi"),
        ({"grid": {"sed": [0]}}, "unknown config field 'sed'"),
        ({"grid": {"sac.memory_size": [1]}}, "unknown config field 'sac.memory_size'"),
        ({"grid": {"seed": []}}, "non-empty list"),
        ({"grid": {"seed": 3}}, "non-empty list"),
        ({"grid": {"seed": [0, 0]}}, "lists a value twice"),
        ({"resources": {"cpu": 1}}, "unknown resources field(s): cpu"),
        ({"resources": {"cpus": 0}}, "resources.cpus must be positive"),
        ({"resources": {"gpus": "many"}}, "must be numbers"),
        ({"max_concurrent": 0}, "max_concurrent"),
        ({"grid": {"method": ["finetune", "nope"]}}, "sweep run method=nope: unknown method"),
        ({"grid": {"eval_every": [100, -1]}}, "eval_every must be positive"),
        ({"grid": {"seed": [1, "1"]}}, "get the same name 'seed=1'"),
        ({"grid": {"start_steps": [1, 2]}}, "both a grid axis and a fixed value"),
        ({"grid": {"sac.start_steps": [1, 2]}}, "both a grid axis and a fixed value"),
    ],
)
def test_bad_sweep_specs_are_refused_before_anything_runs(data, fragment):
    with pytest.raises(ConfigError) as info:
        expand(spec(**data))
    assert fragment in str(info.value)


def test_unknown_base_fields_are_named():
    with pytest.raises(ConfigError, match=r"sweep base: unknown config field.*stepz"):
        expand(parse_spec({"base": {"stepz": 1}}, "x"))


def test_flags_make_a_spec_with_typed_values():
    s = spec_from_flags("f", {}, ["method=finetune,pd", "seed=0,1"], ["steps_per_task=3000"])
    runs = expand(s)
    assert len(runs) == 4 and runs[0].config.steps_per_task == 3000
    assert runs[3].config.seed == 1  # parsed as YAML: an int, not "1"
    with pytest.raises(ConfigError, match="FIELD=VALUE"):
        spec_from_flags("f", {}, ["seed"], [])


def test_reference_preset_covers_cw10():
    runs = expand(load_spec(Path("cw10-references")))
    assert len(runs) == 30
    assert {resolve_sequence(r.config.sequence)[0] for r in runs} == set(CW10)
    assert all(r.config.sequence.startswith("single:") for r in runs)


@pytest.mark.parametrize("path", sorted(Path(__file__).parent.parent.glob("configs/sweeps/*.yaml")))
def test_shipped_sweeps_expand(path):
    assert expand(load_spec(path))


# ------------------------------------------------------------------------------ planning
def tiny_spec(seeds=(0, 1), **base):
    config = tiny_config(sequence="window-close-v3", steps_per_task=300, eval_every=150)
    config = apply_overrides(config, base)
    data = config.to_dict()
    data.pop("seed")
    return parse_spec({"name": "tiny", "base": data, "grid": {"seed": list(seeds)}}, "tiny")


def test_plan_classifies_new_resume_finished_and_refuses_changed_configs(tmp_path):
    s = tiny_spec(seeds=(0, 1, 2))
    runs = expand(s)
    out = tmp_path / "sweep"
    assert [p.status for p in plan_sweep(s, runs, out)] == [NEW, NEW, NEW]
    write_sweep_record(s, plan_sweep(s, runs, out), out)
    # seed=1 started (config written, no summary); seed=2 finished.
    RunDir.create(out / "runs" / "seed=1", runs[1].config, ("window-close-v3",))
    finished = RunDir.create(out / "runs" / "seed=2", runs[2].config, ("window-close-v3",))
    finished.write_summary({"finished": True})
    assert [p.status for p in plan_sweep(s, runs, out)] == [NEW, RESUME, FINISHED]
    # A run records the backend "auto" gave it; the "auto" sweep still knows it as its own.
    assert runs[0].config.sac.update_backend == "auto"
    resolved = dataclasses.replace(
        runs[0].config, sac=dataclasses.replace(runs[0].config.sac, update_backend="compiled")
    )
    RunDir.create(out / "runs" / "seed=0", resolved, ("window-close-v3",))
    assert [p.status for p in plan_sweep(s, runs, out)] == [RESUME, RESUME, FINISHED]
    # The same names with another config: refused, naming the field and both values.
    changed = tiny_spec(seeds=(0, 1, 2), steps_per_task=400)
    with pytest.raises(ConfigError, match=r"steps_per_task 300 \(saved\) vs 400 \(sweep\)"):
        plan_sweep(changed, expand(changed), out)
    # Another sweep's directory, or a directory that is not a sweep: refused.
    other = parse_spec({**s.to_dict(), "name": "other", "resources": {}}, "other")
    with pytest.raises(ConfigError, match="holds sweep 'tiny'"):
        plan_sweep(other, runs, out)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file").write_text("x")
    with pytest.raises(RunDirectoryError, match="not a sweep directory"):
        plan_sweep(s, runs, tmp_path / "junk")


def test_records_count_as_finished_only_when_they_say_so_with_the_same_config(tmp_path):
    s = tiny_spec(seeds=(0, 1, 2))
    runs = expand(s)
    out, records = tmp_path / "sweep", tmp_path / "records"
    write_sweep_record(s, plan_sweep(s, runs, out), out)
    # seed=0: finished records; seed=1: records of a run that had not finished (a copy taken
    # mid-run); seed=2: nothing recorded, finished in the sweep directory before `records`.
    RunDir.create(records / "seed=0", runs[0].config, ("window-close-v3",)).write_summary(
        {"finished": True}
    )
    RunDir.create(records / "seed=1", runs[1].config, ("window-close-v3",)).write_summary(
        {"finished": False}
    )
    done = RunDir.create(out / "runs" / "seed=2", runs[2].config, ("window-close-v3",))
    done.write_summary({"finished": True})
    (done.path / "metrics.jsonl").write_text('{"step": 300}\n')
    plans = plan_sweep(s, runs, out, records)
    assert [(p.status, p.in_records) for p in plans] == [
        (FINISHED, True), (NEW, False), (FINISHED, False),
    ]  # fmt: skip
    # The sweep copies what the records lack (seed=2) and nothing else.
    assert sync_records(plans, records) == ["seed=2"]
    assert (records / "seed=2" / "metrics.jsonl").read_text() == '{"step": 300}\n'
    assert [p.in_records for p in plan_sweep(s, runs, out, records)] == [True, False, True]
    # Records of another config under the same name: refused, naming the field.
    changed = tiny_spec(seeds=(0, 1, 2), steps_per_task=400)
    with pytest.raises(ConfigError, match=r"300 \(saved\) vs 400 \(sweep\).*another records"):
        plan_sweep(changed, expand(changed), tmp_path / "other-sweep", records)
    # A torn summary in the records is an error by name, not an unfinished run to redo.
    (records / "seed=0" / "summary.json").write_text('{"finish')
    with pytest.raises(RunDirectoryError, match=r"records in .*seed=0 are incomplete or corrupt"):
        plan_sweep(s, runs, out, records)


def test_records_from_before_a_field_existed_are_read_as_they_ran(tmp_path):
    """A field added after a run was recorded must not make its records "another config"
    (every committed result would be redone): the saved config is read as the run ran."""
    s = tiny_spec(seeds=(0, 1), method="ecd", replay={"memory_size": 50})  # ecd reads both
    runs = expand(s)
    out, records = tmp_path / "sweep", tmp_path / "records"
    write_sweep_record(s, plan_sweep(s, runs, out), out)
    for run in runs:
        RunDir.create(records / run.name, run.config, ("window-close-v3",)).write_summary(
            {"finished": True}
        )

    def drop(name: str, section: str, field: str) -> None:
        path = records / name / "config.json"
        record = json.loads(path.read_text())
        del record["config"][section][field]
        path.write_text(json.dumps(record))

    # kl_direction's default is what runs did before it existed: still the same run.
    drop("seed=0", "replay", "kl_direction")
    assert [p.in_records for p in plan_sweep(s, runs, out, records)] == [True, True]
    # krr_reduction's is not (runs before it took the mean; the sweep asks for the sum):
    # another run, refused by name.
    drop("seed=1", "replay", "krr_reduction")
    with pytest.raises(ConfigError, match=r"replay\.krr_reduction 'mean' \(saved\) vs 'sum'"):
        plan_sweep(s, runs, out, records)


def test_a_field_the_method_does_not_read_never_makes_another_config(tmp_path):
    """ofss_reset_every read as it was before it existed (1, not 15) is another config for an
    ofss run only: ecd's records stay the same runs (config.METHOD_ONLY_FIELDS)."""
    out = tmp_path / "sweep"
    for method, same in (("ecd", True), ("ofss", False)):
        s = tiny_spec(seeds=(0,), method=method, replay={"memory_size": 50})
        (run,) = expand(s)
        records = tmp_path / method
        RunDir.create(records / run.name, run.config, ("window-close-v3",)).write_summary(
            {"finished": True}
        )
        path = records / run.name / "config.json"
        record = json.loads(path.read_text())
        del record["config"]["replay"]["ofss_reset_every"]
        path.write_text(json.dumps(record))
        if same:
            assert [p.in_records for p in plan_sweep(s, [run], out, records)] == [True]
        else:
            with pytest.raises(ConfigError, match=r"replay\.ofss_reset_every 1 \(saved\) vs 15"):
                plan_sweep(s, [run], out, records)


def test_records_field_is_checked_and_an_unwritable_records_directory_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="records must be a directory path"):
        spec(records=3)
    assert spec(records="results/x").records == "results/x"
    blocker = tmp_path / "file"
    blocker.write_text("x")
    sweep_file = tmp_path / "s.yaml"
    sweep_file.write_text(f"name: s\nbase: {json.dumps(BASE)}\ngrid: {{seed: [0]}}\n")
    result = CliRunner().invoke(
        app,
        ["sweep", str(sweep_file), "--out", str(tmp_path / "sw"), "--records",
         str(blocker / "records"), "--dry-run"],
    )  # fmt: skip
    assert result.exit_code != 0
    assert "records directory" in result.output and "which is a file" in result.output
    assert not (tmp_path / "sw").exists()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_unreachable_ray_address_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"no Ray cluster answers at 127\.0\.0\.1:"):
        check_address(f"127.0.0.1:{_free_port()}", timeout_s=1.0)
    with pytest.raises(ConfigError, match="HOST:PORT"):
        check_address("nowhere")


def test_a_silent_or_foreign_peer_at_the_ray_address_is_named_within_the_bound():
    import http.server
    import threading
    import time

    with socket.socket() as silent:  # accepts (the backlog does), never answers
        silent.bind(("127.0.0.1", 0))
        silent.listen()
        start = time.monotonic()
        with pytest.raises(ConfigError, match=r"did not answer as a Ray \(gRPC\) server within"):
            check_address(f"127.0.0.1:{silent.getsockname()[1]}", timeout_s=0.5)
        assert time.monotonic() - start < 3.0  # a behaviour check, not a benchmark
    web = http.server.HTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=web.serve_forever, daemon=True).start()
    try:
        with pytest.raises(ConfigError, match=r"answered, but not as a Ray \(gRPC\) server"):
            check_address(f"127.0.0.1:{web.server_address[1]}", timeout_s=2.0)
    finally:
        web.shutdown()


def test_a_running_ray_head_passes_the_address_check():
    import ray

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        check_address(ray.get_runtime_context().gcs_address, timeout_s=5.0)
    finally:
        ray.shutdown()


def test_cli_refuses_a_dead_address_and_writes_nothing(tmp_path):
    out = tmp_path / "sweep"
    result = CliRunner().invoke(
        app, ["sweep", "--grid", "seed=0", "--address", f"127.0.0.1:{_free_port()}",
              "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 1 and "no Ray cluster answers" in result.output
    assert "Traceback" not in result.output and not out.exists()


def test_cli_dry_run_prints_the_plan(tmp_path):
    result = CliRunner().invoke(
        app, ["sweep", "--grid", "method=finetune,pd", "--set", "steps_per_task=2000",
              "--out", str(tmp_path / "s"), "--dry-run"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "2 runs" in result.output and "method=pd" in result.output
    assert not (tmp_path / "s").exists()


# ------------------------------------------------------------------------------ on Ray
def test_tiny_sweep_on_local_ray_trains_resumes_and_skips(tmp_path):
    s = tiny_spec(seeds=(0, 1))
    runs = expand(s)
    out = tmp_path / "sweep"
    write_sweep_record(s, plan_sweep(s, runs, out), out)
    # seed=1 was interrupted mid-run (a sweep stopped earlier): this sweep must resume it.
    interrupted = RunDir.create(out / "runs" / "seed=1", runs[1].config, ("window-close-v3",))
    with pytest.raises(TrainingInterrupted):
        Trainer(runs[1].config, interrupted).run(stop_after_step=150)
    first_rows = interrupted.read_metrics()
    assert [r["step"] for r in first_rows] == [150]

    records = tmp_path / "results" / "tiny"  # the committed folder of a checkout
    plans = plan_sweep(s, runs, out, records)
    assert [p.status for p in plans] == [NEW, RESUME]
    seen: list[tuple[dict, dict]] = []  # run_sweep records the sweep (sweep.json), under its lock
    outcome = run_sweep(
        s, plans, None, on_progress=lambda rows, states: seen.append((rows, states)),
        ray_init_kwargs={"num_cpus": 2}, records=records,
    )  # fmt: skip
    assert sorted(outcome.finished) == ["seed=0", "seed=1"] and not outcome.failed
    # Both runs' reports reach the table, and a run that has reported is never shown as queued
    # or starting. (Whether a poll falls between a run's first report and its end is timing.)
    assert {name for rows, _ in seen for name in rows} == {"seed=0", "seed=1"}
    assert all(states[name] in ("running", "finished") for rows, states in seen for name in rows)
    for run in runs:
        run_dir = RunDir(out / "runs" / run.name)
        rows = run_dir.read_metrics()
        assert [r["step"] for r in rows] == [150, 300]
        assert json.loads(run_dir.summary_path.read_text())["finished"]
    assert RunDir(out / "runs" / "seed=1").read_metrics()[0] == first_rows[0]
    record = json.loads((out / "sweep.json").read_text())
    assert set(record["runs"]) == {"seed=0", "seed=1"} and record["git_commit"]

    # Run again: everything is finished, Ray is not even started.
    again = plan_sweep(s, runs, out)
    assert [p.status for p in again] == [FINISHED, FINISHED]
    outcome = run_sweep(s, again, None)
    assert sorted(outcome.skipped) == ["seed=0", "seed=1"] and not outcome.finished

    # Each finished run's records were copied as it finished, byte for byte, no checkpoints.
    for run in runs:
        assert sorted(p.name for p in (records / run.name).iterdir()) == sorted(RECORD_FILES)
        for name in RECORD_FILES:
            assert (records / run.name / name).read_bytes() == (
                out / "runs" / run.name / name
            ).read_bytes()
    # A fresh machine: the checkout has the records, not the sweep directory. Both runs count
    # as finished by the records; nothing is trained again (Ray is not started).
    fresh = tmp_path / "fresh-sweep"
    plans = plan_sweep(s, runs, fresh, records)
    assert [(p.status, p.in_records) for p in plans] == [(FINISHED, True)] * 2
    outcome = run_sweep(s, plans, None, records=records)
    assert sorted(outcome.skipped) == ["seed=0", "seed=1"] and not outcome.finished
    assert not (fresh / "runs").exists()


def test_failed_run_is_reported_not_fatal(tmp_path):
    s = tiny_spec(seeds=(0,))
    runs = expand(s)
    out = tmp_path / "sweep"
    write_sweep_record(s, plan_sweep(s, runs, out), out)
    # A corrupt checkpoint: the run fails with the trainer's message; the sweep reports it.
    run_dir = RunDir.create(out / "runs" / "seed=0", runs[0].config, ("window-close-v3",))
    (run_dir.latest).mkdir(parents=True)
    (run_dir.latest / "trainer.json").write_text("{not json")
    plans = plan_sweep(s, runs, out)
    outcome = run_sweep(s, plans, None, ray_init_kwargs={"num_cpus": 1})
    assert list(outcome.failed) == ["seed=0"]
    assert "checkpoints/latest" in outcome.failed["seed=0"]


def test_sweep_config_equals_a_train_config():
    """A run's config is exactly what `ecd train` would build from the same fields."""
    run = expand(spec(grid={"method": ["ecd"], "seed": [4]}))[0]
    direct = apply_overrides(TrainConfig(), {**BASE, "method": "ecd", "seed": 4})
    assert run.config == direct


def test_gpu_requests_must_match_the_runs_device():
    from ecd_robot.experiments.sweep import check_devices

    cpu_runs = expand(spec(grid={"seed": [0]}))
    with pytest.raises(ConfigError, match="train on the CPU"):
        check_devices(parse_spec({"base": BASE, "resources": {"gpus": 1}}, "g"), cpu_runs)
    cuda = parse_spec({"base": {**BASE, "device": "cuda"}, "grid": {"seed": [0]}}, "c")
    with pytest.raises(ConfigError, match="--gpus-per-run"):
        check_devices(cuda, expand(cuda))
    check_devices(spec(), cpu_runs)  # CPUs only: fine


def test_a_run_no_node_can_host_is_refused(tmp_path):
    s = parse_spec({**tiny_spec(seeds=(0,)).to_dict(), "resources": {"cpus": 64}}, "tiny")
    plans = plan_sweep(s, expand(s), tmp_path / "sweep")
    with pytest.raises(ConfigError, match="no Ray node offers 64 CPU"):
        run_sweep(s, plans, None, ray_init_kwargs={"num_cpus": 2})


def test_sigint_checkpoints_every_run_and_the_same_command_resumes(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "sweep"
    args = ["sweep", "--name", "stop", "--grid", "seed=0,1",
            "--set", "sequence=window-close-v3", "--set", "steps_per_task=3000",
            "--set", "hidden_size=32", "--set", "batch_size=32", "--set", "start_steps=100",
            "--set", "update_after=100", "--set", "eval_every=1000", "--set", "eval_episodes=1",
            "--set", "eval_workers=0", "--set", "checkpoint_every=200",
            "--out", str(out), "--num-cpus", "2"]  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecd_robot.cli", *args], cwd=Path(__file__).parent.parent,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"},
    )  # fmt: skip
    latest = [out / "runs" / f"seed={s}" / "checkpoints" / "latest" for s in (0, 1)]
    deadline = time.time() + 240
    while not all((p / "trainer.json").is_file() for p in latest) and time.time() < deadline:
        time.sleep(0.2)  # both runs have checkpointed once: training is under way
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=240)
    assert proc.returncode == 130, output
    assert "interrupted 2" in output and "run the same command again" in output
    assert "Traceback" not in output
    steps = [json.loads((p / "trainer.json").read_text())["global_step"] for p in latest]
    assert all(0 < s < 3000 for s in steps), steps

    again = subprocess.run(
        [sys.executable, "-m", "ecd_robot.cli", *args], cwd=Path(__file__).parent.parent,
        capture_output=True, text=True, timeout=300, env={**os.environ, "COLUMNS": "200"},
    )  # fmt: skip
    assert again.returncode == 0, again.stdout + again.stderr
    assert "2 to resume" in again.stdout and "finished 2" in again.stdout
    for seed in (0, 1):
        rows = RunDir(out / "runs" / f"seed={seed}").read_metrics()
        assert [r["step"] for r in rows] == [1000, 2000, 3000]


def test_a_second_driver_on_a_live_sweep_is_refused(tmp_path):
    import fcntl

    s = tiny_spec(seeds=(0,))
    out = tmp_path / "sweep"
    plans = plan_sweep(s, expand(s), out)
    out.mkdir(parents=True)
    with (out / ".sweep.lock").open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        with pytest.raises(RunDirectoryError, match="being run by another `ecd sweep`"):
            run_sweep(s, plans, None, ray_init_kwargs={"num_cpus": 1})
    assert not (out / "sweep.json").exists()  # the live driver's record is left alone


def test_cpus_per_run_default_to_the_runs_processes():
    from ecd_robot.experiments.sweep import run_cpus

    s = parse_spec({"base": {**BASE, "eval_workers": 2}, "grid": {"seed": [0]}}, "c")
    (run,) = expand(s)
    assert run_cpus(s, run.config) == 3  # the trainer and its 2 evaluation workers
    pinned = parse_spec({**s.to_dict(), "resources": {"cpus": 1}}, "c")
    assert run_cpus(pinned, run.config) == 1


def test_cli_refuses_a_set_that_a_file_grid_also_varies(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("name: s\nbase: {sequence: push-v3}\ngrid: {seed: [0, 1]}\n")
    result = CliRunner().invoke(
        app, ["sweep", str(path), "--set", "seed=3", "--out", str(tmp_path / "o"), "--dry-run"]
    )
    assert result.exit_code == 1 and "both a grid axis and a fixed value" in result.output
    result = CliRunner().invoke(
        app, ["sweep", str(path), "--grid", "seed=5,6", "--out", str(tmp_path / "o"), "--dry-run"]
    )
    assert result.exit_code == 0 and "seed=5" in result.output and "seed=0" not in result.output


def test_values_are_checked_against_the_fields_types(tmp_path):
    path = tmp_path / "s.yaml"
    # PyYAML reads 1e4 (no dot) as a string: it is still the float the field wants.
    path.write_text("base: {replay: {kl_weight: 1e4}, steps_per_task: 5.0e3}\ngrid: {seed: [0]}\n")
    (run,) = expand(load_spec(path))
    assert run.config.replay.kl_weight == 10_000.0 and run.config.steps_per_task == 5000
    assert isinstance(run.config.steps_per_task, int)
    for bad, fragment in (
        ({"steps_per_task": 5.5}, "steps_per_task must be int, got 5.5"),
        ({"sac": {"lr": "fast"}}, "sac.lr must be float, got 'fast'"),
        ({"record_eval": 1}, "record_eval must be bool"),
        ({"method": 3}, "method must be str"),
    ):
        with pytest.raises(ConfigError, match=fragment):
            expand(parse_spec({"base": bad}, "t"))


def test_errors_without_a_message_are_named_by_type():
    import ray

    from ecd_robot.experiments.sweep import error_line

    assert error_line(ray.exceptions.TaskCancelledError()) == "TaskCancelledError"
    assert error_line(RuntimeError("first\nlast line")) == "last line"
