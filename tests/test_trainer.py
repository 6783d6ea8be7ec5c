import json

import numpy as np
import pytest
import torch
from conftest import tiny_config

from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence
from ecd_robot.errors import (
    CheckpointError,
    NonFiniteLossError,
    RunDirectoryError,
    TrainingInterrupted,
)
from ecd_robot.policy import load_policy


def start(tmp_path, name, config):
    run = RunDir.create(tmp_path / name, config, resolve_sequence(config.sequence))
    return run, Trainer(config, run)


def successes(run):
    return [(r["step"], r["success"], r["success_deterministic"]) for r in run.read_metrics()]


def final_weights(run):
    policy = load_policy(run.policy_path)
    return {k: v.clone() for k, v in policy.actor.state_dict().items()}


def test_run_writes_metrics_checkpoints_and_summary(tmp_path, tiny):
    run, trainer = start(tmp_path, "full", tiny)
    summary = trainer.run()
    rows = run.read_metrics()
    # evaluations at global steps 400, 800, 1000 (task end), 1200, 1600, 2000
    assert [r["step"] for r in rows] == [400, 800, 1000, 1200, 1600, 2000]
    assert [r["train_task"] for r in rows] == [0, 0, 0, 1, 1, 1]
    assert all(len(r["success"]) == 2 for r in rows)
    assert summary["finished"] and summary["evaluations"] == 6
    assert summary["buffer_size_per_task"] == [0, 0]
    assert json.loads(run.summary_path.read_text())["average_performance"] == pytest.approx(
        summary["average_performance"]
    )
    for i, name in enumerate(resolve_sequence(tiny.sequence)):
        assert run.task_policy_path(i, name).is_file()
    policy = load_policy(run.policy_path)
    assert policy.tasks == ("window-close-v3", "faucet-close-v3")
    assert policy.act(np.zeros(12), "faucet-close-v3").shape == (4,)


@pytest.mark.parametrize("stop_at", [700, 1000])  # mid-task, and exactly at the task boundary
def test_resume_reaches_the_same_result(tmp_path, tiny, stop_at):
    run_a, trainer_a = start(tmp_path, "a", tiny)
    trainer_a.run()

    run_b, trainer_b = start(tmp_path, "b", tiny)
    with pytest.raises(TrainingInterrupted):
        trainer_b.run(stop_after_step=stop_at)
    # A later Trainer (a new process in real use) continues from the checkpoint.
    torch.manual_seed(12345)  # the resumed run must not depend on the caller's RNG state
    resumed = Trainer.resume(run_b)
    assert resumed.state.global_step >= stop_at
    resumed.run()
    # The summary names the resume and the code that continued it; the uninterrupted run's
    # has none.
    resumes = run_b.read_summary()["resumes"]
    assert [r["step"] for r in resumes] == [resumed.state.resumes[0]["step"]]
    assert resumes[0]["step"] >= stop_at and len(resumes[0]["git_commit"]) >= 7
    assert run_a.read_summary()["resumes"] == []

    assert successes(run_a) == successes(run_b)
    wa, wb = final_weights(run_a), final_weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


def test_perfect_memory_keeps_every_transition(tmp_path):
    config = tiny_config(method="perfect_memory")
    _run, trainer = start(tmp_path, "pm", config)
    summary = trainer.run()
    assert len(trainer.buffer) == 2 * config.steps_per_task
    assert set(np.unique(trainer.buffer.task).tolist()) == {0, 1}
    assert summary["buffer_size_per_task"] == [1000, 1000]


def test_finetune_resets_the_buffer_per_task(tmp_path, tiny):
    _run, trainer = start(tmp_path, "ft", tiny)
    trainer.run()
    assert len(trainer.buffer) == tiny.steps_per_task
    assert set(np.unique(trainer.buffer.task[: len(trainer.buffer)]).tolist()) == {1}


def test_existing_run_directory_is_never_overwritten(tmp_path, tiny):
    start(tmp_path, "x", tiny)
    with pytest.raises(RunDirectoryError, match="already exists"):
        RunDir.create(tmp_path / "x", tiny, resolve_sequence(tiny.sequence))


def test_corrupt_checkpoint_names_the_file(tmp_path, tiny):
    run, trainer = start(tmp_path, "c", tiny)
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=500)
    (run.latest / "state.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=r"state\.pt"):
        Trainer.resume(run)
    (run.latest / "buffer.npz").unlink()
    with pytest.raises(CheckpointError, match=r"buffer\.npz"):
        Trainer.resume(run)


def test_nan_loss_stops_with_location_and_keeps_the_run(tmp_path, tiny, monkeypatch):
    run, trainer = start(tmp_path, "nan", tiny)
    original = trainer.method.sample_batch
    calls = {"n": 0}

    def poisoned(ctx):
        batch = original(ctx)
        calls["n"] += 1
        if calls["n"] == 700:  # an update in the second half of task 0
            batch.reward[0] = float("nan")
        return batch

    monkeypatch.setattr(trainer.method, "sample_batch", poisoned)
    with pytest.raises(NonFiniteLossError) as info:
        trainer.run()
    message = str(info.value)
    assert "window-close-v3" in message and "step" in message
    assert (run.latest / "state.pt").is_file()  # the periodic checkpoint survives
    assert any(p.name.startswith("nonfinite-step-") for p in run.checkpoints.iterdir())
    resumed = Trainer.resume(run)  # and the run can be continued from it
    assert resumed.state.global_step > 0


def test_a_kill_between_checkpoint_renames_still_resumes(tmp_path, tiny):
    run, trainer = start(tmp_path, "k", tiny)
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=600)
    run.latest.rename(run.latest.with_name("latest.old"))  # as if killed mid-swap
    resumed = Trainer.resume(run)
    assert resumed.state.global_step == 600


def test_two_trainers_never_share_a_run(tmp_path, tiny):
    run, _ = start(tmp_path, "lock", tiny)
    with run.exclusive(), pytest.raises(RunDirectoryError, match="another process"):
        Trainer(tiny, run).run()


def test_resuming_a_run_that_is_still_training_changes_nothing(tmp_path, tiny):
    run, trainer = start(tmp_path, "live", tiny)
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=700)
    # A row past the checkpoint, as the live process would have written it by now.
    with run.metrics_path.open("a") as f:
        f.write(json.dumps({"step": 1900, "success": [0.0, 0.0]}) + "\n")
    before = run.metrics_path.read_text()
    with run.exclusive():  # the live process holds the lock
        second = Trainer.resume(run)
        with pytest.raises(RunDirectoryError, match="another process"):
            second.run()
    assert run.metrics_path.read_text() == before
    summary = Trainer.resume(run).run()  # once it is free, resuming drops the lost rows
    assert [r["step"] for r in run.read_metrics()] == [400, 800, 1000, 1200, 1600, 2000]
    assert summary["finished"]


def test_record_eval_records_every_evaluation_episode_under_the_run(tmp_path):
    config = tiny_config(sequence="window-close-v3", steps_per_task=400, eval_every=400,
                         eval_deterministic_episodes=0, record_eval=True)  # fmt: skip
    run, trainer = start(tmp_path, "rec", config)
    trainer.run()
    recorded = sorted((run.path / "recordings").rglob("*.mcap"))
    from ecd_robot.recording.reader import load_episode

    rows = [json.loads(line) for line in (run.path / "metrics.jsonl").read_text().splitlines()]
    assert len(recorded) == len(rows)  # one task, one stochastic episode per evaluation
    episode = load_episode(recorded[-1])
    assert episode.outcome["success"] == bool(rows[-1]["success"][0])


def test_a_damaged_checkpoint_is_refused_and_never_overwritten(tmp_path, tiny):
    """Red team (data loss): a resume must not take a damaged checkpoint for 'no checkpoint'
    and restart at step 0 over it."""
    run, trainer = start(tmp_path, "d", tiny)
    with pytest.raises(TrainingInterrupted):
        trainer.run(stop_after_step=1200)  # past task 0's end: a finished task on disk
    (run.latest / "trainer.json").unlink()
    before = {p: p.stat().st_mtime_ns for p in run.latest.iterdir()}
    rows = len(run.read_metrics())
    with pytest.raises(CheckpointError, match=r"damaged \(missing trainer\.json\)"):
        Trainer.resume(run)
    assert {p: p.stat().st_mtime_ns for p in run.latest.iterdir()} == before
    assert len(run.read_metrics()) == rows
    # The whole training state gone, with a finished task left: refused as well.
    for p in run.latest.iterdir():
        p.unlink()
    run.latest.rmdir()
    with pytest.raises(CheckpointError, match="finished tasks"):
        Trainer.resume(run)
    assert len(run.read_metrics()) == rows


def test_a_cuda_run_saves_the_cuda_rng_it_restores(tmp_path, monkeypatch):
    """The CUDA generator is saved beside the CPU one (it was loaded on resume but never
    saved). No GPU here: the SAC is stood in for by its two attributes the save reads, and
    torch.cuda's getter by a recorded state."""
    import types

    import torch

    from ecd_robot.continual.checkpoint import save_training_state

    cuda_state = torch.arange(16, dtype=torch.uint8)
    monkeypatch.setattr(torch.cuda, "get_rng_state", lambda device=None: cuda_state)
    sac = types.SimpleNamespace(state_dict=lambda: {}, device=torch.device("cuda"))
    buffer = types.SimpleNamespace(save=lambda path: path.write_bytes(b""))
    method = types.SimpleNamespace(state_arrays=lambda: {})
    save_training_state(tmp_path, sac, buffer, method, {"global_step": 0})
    blob = torch.load(tmp_path / "state.pt", weights_only=True)
    assert torch.equal(blob["cuda_rng"], cuda_state)
    sac.device = torch.device("cpu")
    save_training_state(tmp_path, sac, buffer, method, {"global_step": 0})
    assert "cuda_rng" not in torch.load(tmp_path / "state.pt", weights_only=True)


def test_evaluations_run_beside_the_training_and_a_resumed_run_gives_the_same_result(
    tmp_path, tiny
):
    """With workers, an evaluation is submitted and training goes on; its row is written when
    the next evaluation or a checkpoint collects it, and a run interrupted with evaluations in
    flight and resumed ends with the rows and weights of the run that was not."""
    import dataclasses

    beside = dataclasses.replace(tiny, eval_workers=1)
    run_a, trainer_a = start(tmp_path, "a", beside)
    trainer_a.run()

    run_b, trainer_b = start(tmp_path, "b", beside)
    submitted = trainer_b._evaluate
    after_submit = []

    def evaluate_and_look():
        submitted()
        after_submit.append((trainer_b._pending is not None, len(run_b.read_metrics())))

    trainer_b._evaluate = evaluate_and_look
    with pytest.raises(TrainingInterrupted):
        trainer_b.run(stop_after_step=700)
    # Right after each submit its row is not written yet: the training went on without it
    # (evaluations at steps 400 and 800; the stop comes at the episode's end, step 800).
    assert after_submit == [(True, 0), (True, 1)]
    assert [r["step"] for r in run_b.read_metrics()] == [400, 800]  # the checkpoint collected
    resumed = Trainer.resume(run_b)
    resumed.run()
    assert [r["step"] for r in run_b.read_metrics()] == [400, 800, 1000, 1200, 1600, 2000]
    assert successes(run_a) == successes(run_b)
    wa, wb = final_weights(run_a), final_weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


def test_a_run_trains_the_same_with_and_without_evaluation_workers(tmp_path, tiny):
    """Evaluating in the training process leaves the training's random draws alone."""
    import dataclasses

    run_a, trainer_a = start(tmp_path, "here", tiny)
    trainer_a.run()
    run_b, trainer_b = start(tmp_path, "workers", dataclasses.replace(tiny, eval_workers=1))
    trainer_b.run()
    assert successes(run_a) == successes(run_b)
    wa, wb = final_weights(run_a), final_weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)
