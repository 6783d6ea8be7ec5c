"""Learning from demonstrations in the trainer: the bc learner, sac with demos, demo sources."""

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch
from conftest import tiny_config

from ecd_robot.config import DemoConfig, SACConfig
from ecd_robot.continual.registry import check_train_config
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import demos as demos_module
from ecd_robot.envs import resolve_sequence
from ecd_robot.envs.demos import demo_source
from ecd_robot.envs.expert import ExpertDataset, collect_expert_data
from ecd_robot.errors import CheckpointError, ConfigError, TrainingInterrupted, UnknownNameError
from ecd_robot.policy import load_policy


def bc_config(tmp_path, **overrides):
    demo = overrides.pop("demo", DemoConfig(demos=2, demo_cache=str(tmp_path / "cache")))
    base = dict(
        learner="bc", steps_per_task=300, eval_every=150, checkpoint_every=100, demo=demo,
        replay=dataclasses.replace(tiny_config().replay, memory_size=100),
    )  # fmt: skip
    base.update(overrides)
    return tiny_config(**base)


def start(tmp_path, name, config):
    run = RunDir.create(tmp_path / name, config, resolve_sequence(config.sequence))
    return run, Trainer(config, run)


def weights(run):
    return {k: v.clone() for k, v in load_policy(run.policy_path).actor.state_dict().items()}


def test_checkpoints_follow_the_schedule_and_a_task_end_stands_in_for_a_due_one(
    tmp_path, monkeypatch
):
    written = []
    checkpoint = Trainer._checkpoint

    def recording(self, where=None):
        written.append((self.state.global_step, where is None, self.state.next_checkpoint))
        checkpoint(self, where)

    monkeypatch.setattr(Trainer, "_checkpoint", recording)
    # A periodic checkpoint due at a task's end is that task-end checkpoint: none one step later.
    _, trainer = start(tmp_path, "aligned", bc_config(tmp_path, checkpoint_every=300))
    trainer.run()
    assert [step for step, _, _ in written] == [300, 600, 600]  # the task ends, the finished run
    # Each checkpoint holds the schedule after it: a run resumed from it checkpoints no sooner.
    assert all(due > step for step, latest, due in written if latest)
    written.clear()
    _, trainer = start(tmp_path, "between", bc_config(tmp_path, checkpoint_every=200))
    trainer.run()
    assert [step for step, _, _ in written] == [200, 300, 400, 600, 600]


def test_bc_run_clones_each_task_into_the_run_directory(tmp_path):
    run, trainer = start(tmp_path, "bc", bc_config(tmp_path, method="pd"))
    summary = trainer.run()
    rows = run.read_metrics()
    # steps are cloning steps: evaluations every 150 of them, at the end of each task too
    assert [r["step"] for r in rows] == [150, 300, 450, 600]
    assert [r["train_task"] for r in rows] == [0, 0, 1, 1]
    assert rows[0]["train"]["bc_loss"] > rows[1]["train"]["bc_loss"]  # the loss falls
    assert summary["learner"] == "bc" and summary["finished"]
    assert summary["buffer_size_per_task"] == [100, 100]
    # the memory is built from the demonstrations, with the cloned head's Gaussian on them
    memory = trainer.method.task_memory(0)
    demos = demo_source(trainer.config).load("window-close-v3", 0)
    assert np.isin(memory.obs[:, 0], demos.obs[:, 0]).all()
    assert memory.log_std_old.mean() < -0.8  # the spread was learned, not left at its init
    assert trainer.state.updates == 600


def test_bc_learns_a_task_from_five_demonstrations(tmp_path):
    # The full Continual World network; scored on the stochastic policy, as every CW metric is.
    config = bc_config(
        tmp_path, sequence="single:faucet-close-v3", steps_per_task=400, eval_every=400,
        eval_episodes=5, sac=SACConfig(), demo=DemoConfig(demos=5, demo_cache=str(tmp_path)),
    )  # fmt: skip
    run, trainer = start(tmp_path, "learn", config)
    trainer.run()
    row = run.read_metrics()[-1]
    assert row["success"][0] >= 0.8, row


@pytest.mark.parametrize("stop_at", [220, 300])  # mid-task, and exactly at the task boundary
def test_bc_resume_reaches_the_same_result(tmp_path, stop_at):
    config = bc_config(tmp_path, method="ecd", replay=dataclasses.replace(
        tiny_config().replay, memory_size=60, distill_iterations=3, state_pool=20))  # fmt: skip
    run_a, trainer_a = start(tmp_path, "a", config)
    trainer_a.run()
    run_b, trainer_b = start(tmp_path, "b", config)
    with pytest.raises(TrainingInterrupted):
        trainer_b.run(stop_after_step=stop_at)
    torch.manual_seed(999)
    resumed = Trainer.resume(run_b)
    assert resumed.state.global_step == stop_at
    resumed.run()
    assert [r["success"] for r in run_a.read_metrics()] == [
        r["success"] for r in run_b.read_metrics()
    ]
    wa, wb = weights(run_a), weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


def test_bc_with_perfect_memory_counts_the_demonstrations_it_keeps(tmp_path):
    _run, trainer = start(tmp_path, "pm", bc_config(tmp_path, method="perfect_memory"))
    summary = trainer.run()
    assert summary["buffer_size_per_task"] == [400, 400]  # 2 episodes x 200 steps each
    assert set(np.unique(trainer.buffer.task[: len(trainer.buffer)]).tolist()) == {0, 1}


def test_agem_projects_against_the_cloning_loss(tmp_path):
    _run, trainer = start(tmp_path, "agem", bc_config(tmp_path, method="agem", replay=dataclasses.
        replace(tiny_config().replay, agem_memory_size=100)))  # fmt: skip
    trainer.run()
    assert trainer.method.projections > 0


def test_sac_with_demos_fills_half_of_every_batch(tmp_path):
    config = tiny_config(
        steps_per_task=400, eval_every=400, checkpoint_every=200,
        demo=DemoConfig(demos=1, demo_cache=str(tmp_path / "cache"), bc_warm_start=20),
    )  # fmt: skip
    _run, trainer = start(tmp_path, "sac", config)
    seen = []
    original = trainer.sac.update

    def spy(batch, hooks=None):
        seen.append(batch.obs.shape[0])
        demo_rows = batch.obs[32:]
        assert trainer.demo_buffer is not None
        stored = torch.from_numpy(trainer.demo_buffer.obs[: len(trainer.demo_buffer)])
        assert all((stored == row).all(-1).any() for row in demo_rows[:4])
        return original(batch, hooks)

    trainer.sac.update = spy
    trainer.run()
    assert seen and set(seen) == {64}  # 32 online + 32 demonstrated rows
    assert len(trainer.demo_buffer) == 200  # the current task's episode, not the old task's
    assert int(trainer.demo_buffer.task[0]) == 1


def test_sac_with_demos_resumes_exactly(tmp_path):
    config = tiny_config(
        steps_per_task=400, eval_every=200, checkpoint_every=200,
        demo=DemoConfig(demos=1, demo_cache=str(tmp_path / "cache")),
    )  # fmt: skip
    run_a, trainer_a = start(tmp_path, "a", config)
    trainer_a.run()
    run_b, trainer_b = start(tmp_path, "b", config)
    with pytest.raises(TrainingInterrupted):
        trainer_b.run(stop_after_step=500)
    Trainer.resume(run_b).run()
    wa, wb = weights(run_a), weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


# ------------------------------------------------------------------------ demo sources
def write_demos(directory, task, episodes=2, seed=0, layout="cw12", name=None):
    data = collect_expert_data(task, episodes, noise=0.1, seed=seed, obs_layout=layout)
    path = directory / f"{name or task}.npz"
    data.save(path)
    return path, data


def test_demos_dir_concatenates_a_tasks_files_and_takes_the_first_episodes(tmp_path):
    write_demos(tmp_path, "push-v3", episodes=2, seed=0, name="push-v3-a")
    _, second = write_demos(tmp_path, "push-v3", episodes=3, seed=1, name="push-v3-b")
    write_demos(tmp_path, "push-wall-v3", episodes=1)  # must not be read as push-v3
    source = demo_source(bc_config(tmp_path, demo=DemoConfig(demos_dir=str(tmp_path))))
    everything = source.load("push-v3", 0)
    assert len(everything.episode_success) == 5 and len(everything) == 1000
    assert np.array_equal(np.unique(everything.episode), np.arange(5))
    np.testing.assert_array_equal(everything.obs[400:], second.obs)
    first3 = demo_source(
        bc_config(tmp_path, demo=DemoConfig(demos=3, demos_dir=str(tmp_path)))
    ).load("push-v3", 0)
    assert len(first3) == 600 and len(first3.episode_success) == 3


def test_scripted_demos_are_cached_and_a_damaged_cache_is_collected_again(tmp_path):
    source = demo_source(bc_config(tmp_path))
    first = source.load("window-close-v3", 0)
    (cached,) = (tmp_path / "cache").glob("window-close-v3-*.npz")
    again = source.load("window-close-v3", 0)
    np.testing.assert_array_equal(first.obs, again.obs)
    cached.write_bytes(cached.read_bytes()[:100])
    np.testing.assert_array_equal(source.load("window-close-v3", 0).action, first.action)
    other_seed = demo_source(bc_config(tmp_path, seed=4)).load("window-close-v3", 0)
    assert not np.array_equal(other_seed.obs, first.obs)  # each seed its own demonstrations


def test_runs_side_by_side_collect_a_cache_entry_once(tmp_path, monkeypatch):
    # Two loads at once (a sweep's ecd and pd of one seed): one collects, the other waits
    # on the entry's lock and reads what the first saved.
    calls = []

    def slow_collect(*args, **kwargs):
        calls.append(args)
        time.sleep(0.3)  # both loads are inside load() before the first one saves
        return collect_expert_data(*args, **kwargs)

    monkeypatch.setattr(demos_module, "collect_expert_data", slow_collect)
    source = demo_source(bc_config(tmp_path))
    with ThreadPoolExecutor(2) as pool:
        first, second = pool.map(lambda _: source.load("window-close-v3", 0), range(2))
    assert len(calls) == 1
    np.testing.assert_array_equal(first.obs, second.obs)
    # An unwritable cache still gives demonstrations (collected, not kept).
    blocked = tmp_path / "file"
    blocked.write_text("")
    unlocked = demo_source(bc_config(tmp_path, demo=DemoConfig(demos=2, demo_cache=str(blocked))))
    np.testing.assert_array_equal(unlocked.load("window-close-v3", 0).obs, first.obs)


def bad_dir_config(tmp_path, **demo):
    return bc_config(tmp_path, sequence="push-v3", demo=DemoConfig(demos_dir=str(tmp_path), **demo))


def test_bad_demonstrations_are_refused_before_anything_trains(tmp_path, monkeypatch):
    with pytest.raises(UnknownNameError, match="unknown learner 'ppo'; valid learners: sac"):
        tiny_config(learner="ppo").validate()
    with pytest.raises(UnknownNameError, match=r"unknown demo\.bc_labels value 'clean'"):
        bc_config(tmp_path, demo=DemoConfig(demos=2, bc_labels="clean")).validate()
    with pytest.raises(ConfigError, match="--learner bc learns from demonstrations"):
        tiny_config(learner="bc").validate()
    with pytest.raises(ConfigError, match="--bc-warm-start needs demonstrations"):
        tiny_config(demo=DemoConfig(bc_warm_start=10)).validate()
    with pytest.raises(ConfigError, match="demo_noise"):
        bc_config(tmp_path, demo=DemoConfig(demos=2, demo_noise=float("nan"))).validate()
    with pytest.raises(ConfigError, match="more than the 400 demonstration transitions"):
        check_train_config(bc_config(tmp_path, method="pd", replay=dataclasses.replace(
            tiny_config().replay, memory_size=1000)))  # fmt: skip
    monkeypatch.setattr(demos_module, "has_scripted_expert", lambda task: task != "push-v3")
    with pytest.raises(ConfigError, match="no scripted expert for push-v3"):
        bc_config(tmp_path, sequence="push-v3,hammer-v3").validate()
    monkeypatch.undo()

    with pytest.raises(ConfigError, match="does not exist"):
        bc_config(tmp_path, demo=DemoConfig(demos_dir=str(tmp_path / "nope"))).validate()
    with pytest.raises(ConfigError, match="no demonstrations for push-v3"):
        bad_dir_config(tmp_path).validate()
    path, data = write_demos(tmp_path, "hammer-v3", name="push-v3")  # another task's data
    with pytest.raises(CheckpointError, match="holds task 'hammer-v3', not push-v3"):
        bad_dir_config(tmp_path).validate()
    write_demos(tmp_path, "push-v3", layout="full39", name="push-v3")
    with pytest.raises(CheckpointError, match="observation layout 'full39'"):
        bad_dir_config(tmp_path).validate()
    path, data = write_demos(tmp_path, "push-v3", name="push-v3")
    with pytest.raises(ConfigError, match="more episodes of push-v3"):
        bad_dir_config(tmp_path, demos=5).validate()
    blob = path.read_bytes()
    path.write_bytes(blob[: len(blob) // 2])  # truncated
    with pytest.raises(CheckpointError, match="missing or corrupt"):
        bad_dir_config(tmp_path).validate()
    path.write_bytes(b"not a zip file at all")
    with pytest.raises(CheckpointError, match="missing or corrupt"):
        bad_dir_config(tmp_path).validate()
    empty = dataclasses.replace(data, **{k: getattr(data, k)[:0] for k in (
        "obs", "action", "reward", "next_obs", "done", "episode")})  # fmt: skip
    empty.save(path)
    with pytest.raises(CheckpointError, match="holds no transitions"):
        bad_dir_config(tmp_path).validate()
    nan = dataclasses.replace(data, action=np.full_like(data.action, np.nan))
    nan.save(path)
    with pytest.raises(CheckpointError, match="action holds NaN"):
        bad_dir_config(tmp_path).validate()
    assert isinstance(ExpertDataset.load(path), ExpertDataset)


def test_dagger_adds_expert_labelled_rounds_and_resumes_exactly(tmp_path):
    demo = DemoConfig(demos=1, demo_cache=str(tmp_path / "cache"), dagger_rounds=2,
                      dagger_episodes=1)  # fmt: skip
    config = bc_config(tmp_path, learner="dagger", demo=demo)
    run_a, trainer_a = start(tmp_path, "a", config)
    trainer_a.run()
    # the last task's buffer: its demonstration, then one policy episode per round (at 100, 200)
    assert len(trainer_a.buffer) == 3 * 200
    assert trainer_a.state.aggregated == 2
    run_b, trainer_b = start(tmp_path, "b", config)
    with pytest.raises(TrainingInterrupted):
        trainer_b.run(stop_after_step=450)  # task 2, between its two rounds
    Trainer.resume(run_b).run()
    wa, wb = weights(run_a), weights(run_b)
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=0, atol=0)


def test_expert_labels_are_the_experts_whoever_acts():
    from ecd_robot.envs.expert import expert_labelled_rollouts, scripted_policy

    arrays, _ = expert_labelled_rollouts("push-v3", 1, lambda obs, raw: -raw, seed=0)
    assert np.allclose(arrays["action"], -arrays["expert_action"], atol=1e-6)
    expert = scripted_policy("push-v3")
    arrays39, _ = expert_labelled_rollouts("push-v3", 1, lambda o, r: -r, 0, obs_layout="full39")
    relabelled = np.clip([expert.get_action(o.astype(np.float64)) for o in arrays39["obs"]], -1, 1)
    np.testing.assert_allclose(relabelled, arrays39["expert_action"], atol=1e-5)


def test_dagger_needs_a_scripted_expert(tmp_path, monkeypatch):
    write_demos(tmp_path, "push-v3")
    monkeypatch.setattr(demos_module, "has_scripted_expert", lambda task: False)
    with pytest.raises(ConfigError, match="--learner dagger asks the scripted expert"):
        bc_config(tmp_path, sequence="push-v3", learner="dagger",
                  demo=DemoConfig(demos_dir=str(tmp_path))).validate()  # fmt: skip
