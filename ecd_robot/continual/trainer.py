"""The sequential trainer: learns the tasks of a sequence one after another.

For each task: `method.on_task_start` -> learning -> evaluation of *all* tasks every
`eval_every` steps -> `method.on_task_end` -> checkpoint. The method may add loss terms and mix
replay into batches whichever learner runs:

- `sac`: interaction and SAC updates; a step is an environment step. With demonstrations they
  sit in their own buffer and fill `demo_fraction` of every batch (RLPD's symmetric sampling),
  optionally after `bc_warm_start` cloning steps of the task's head.
- `bc`: behaviour cloning of the task's head on its demonstrations (they fill the replay buffer,
  so a method's memory is built from them); a step is a gradient step.
- `dagger`: `bc`, and at `dagger_rounds` evenly spaced steps the current (stochastic) policy
  runs `dagger_episodes` episodes whose states the scripted expert labels; they join the buffer.
  Cloning alone learns the expert's states only, and small errors lead the policy off them
  (measured: hammer's success swung 0.0-0.8 between evaluations); DAgger (Ross et al., 2011)
  teaches the way back.

Checkpoints are taken only at episode boundaries (every step for `bc`), so a resumed run
continues exactly as the uninterrupted one would have.
"""

from __future__ import annotations

import dataclasses
import signal
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ecd_robot.config import CLONING_LEARNERS, TrainConfig, provenance
from ecd_robot.continual.checkpoint import load_training_state, save_training_state
from ecd_robot.continual.evaluation import Evaluator, PendingEvaluation
from ecd_robot.continual.kl_monitor import KlMonitor
from ecd_robot.continual.methods import ContinualMethod, TaskContext
from ecd_robot.continual.metrics import ROW_BUFFER_SIZE_PER_TASK, smoothing_window, summarize
from ecd_robot.continual.registry import check_train_config, make_method, method_class
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.envs import (
    ACTION_DIM,
    ContinualWorldEnv,
    observation_dim,
    project_observation,
    resolve_sequence,
)
from ecd_robot.envs.demos import demo_source
from ecd_robot.envs.seeding import episode_seed
from ecd_robot.envs.task_envs import make_task_env, ur5e_env_options
from ecd_robot.errors import (
    CheckpointError,
    ConfigError,
    NonFiniteLossError,
    TrainingInterrupted,
)
from ecd_robot.policy import PolicyMeta, identity_normalisation, save_policy
from ecd_robot.rl.bc import BehaviourCloning
from ecd_robot.rl.networks import NetworkSpec, workspace_normalisation
from ecd_robot.rl.replay import Batch, ReplayBuffer
from ecd_robot.rl.sac import SAC


def _code() -> dict[str, Any]:
    """The commit (and whether the tree was dirty) of the code running now."""
    code = provenance()
    return {"git_commit": code["git_commit"], "git_dirty": code["git_dirty"]}


@dataclass
class TrainerState:
    """Counters and RNG states; JSON-serialisable, saved with every checkpoint."""

    global_step: int = 0
    task_index: int = 0
    task_step: int = 0
    eval_index: int = 0
    updates: int = 0
    episodes: int = 0
    next_checkpoint: int = 0
    wall_time_s: float = 0.0
    rng: dict[str, Any] = field(default_factory=dict)
    env_rng: dict[str, Any] | None = None
    accumulator: dict[str, Any] = field(default_factory=dict)
    memory_build_s: list[float] = field(default_factory=list)  # per finished task
    aggregated: int = 0  # dagger: aggregation rounds done in the current task
    finished: bool = False
    # Keep the state at the end of the first task's learning (checkpoints/first-task-learned),
    # for other methods' runs to branch from (continual/branching.py).
    keep_first_task: bool = False
    # Every resume: the step it continued from and the code that continued it (config.json
    # records the code that started the run), so a run continued by newer code says so. A
    # branched run's entries are its trunk's, then the branch (`branched_from`: the trunk).
    resumes: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Progress:
    """What the CLI's progress display shows; passed to the callback after every episode."""

    task_index: int
    task_name: str
    num_tasks: int
    task_step: int
    steps_per_task: int
    global_step: int
    steps_per_s: float
    last_success: list[float] | None
    event: str = "episode"  # episode | evaluation | task_end | message
    message: str = ""


ProgressCallback = Callable[[Progress], None]
DAGGER_SEED_STREAM = 300_007  # apart from training, evaluation and demonstration seeds
BC_PROGRESS_EVERY = 100  # cloning steps between progress reports (SAC reports every episode)


@dataclass
class _Accumulator:
    """Training statistics between two evaluations."""

    losses: dict[str, float] = field(default_factory=dict)
    updates: int = 0
    episode_returns: list[float] = field(default_factory=list)
    episode_successes: list[float] = field(default_factory=list)

    def add_losses(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.losses[k] = self.losses.get(k, 0.0) + v
        self.updates += 1

    def row(self) -> dict[str, float]:
        out = {k: v / self.updates for k, v in self.losses.items()} if self.updates else {}
        if self.episode_returns:
            out["episode_return"] = float(np.mean(self.episode_returns))
            out["episode_success"] = float(np.mean(self.episode_successes))
        out["episodes"] = len(self.episode_returns)
        return out


class Trainer:
    """Runs a continual-learning experiment into a run directory."""

    def __init__(
        self,
        config: TrainConfig,
        run: RunDir,
        progress: ProgressCallback | None = None,
        reference_aucs: list[float | None] | None = None,
        *,
        start_weights: bool = True,
        keep_first_task: bool = False,
    ) -> None:
        """`start_weights`: apply `config.init_policy` (a resumed run has its own weights);
        `keep_first_task`: keep the first task's learned state for branches."""
        config = check_train_config(config)
        self.config = config
        self.run_dir = run
        self.progress = progress
        self.reference_aucs = reference_aucs
        self.tasks = resolve_sequence(config.sequence)
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        if config.device == "cuda" and not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for but torch sees no CUDA device")
        self.obs_dim = observation_dim(config.obs_layout)
        self.spec = NetworkSpec(
            obs_dim=self.obs_dim,
            action_dim=ACTION_DIM,
            num_tasks=len(self.tasks),
            hidden_size=config.sac.hidden_size,
            hidden_layers=config.sac.hidden_layers,
            log_std_min=config.sac.log_std_min,
            log_std_max=config.sac.log_std_max,
            leaky_slope=config.sac.leaky_slope,
            layer_norm_eps=config.sac.layer_norm_eps,
            init=config.sac.network_init,
            weight_owners=method_class(config.method).weight_owners,
        )
        self.cloning = config.learner in CLONING_LEARNERS
        if self.cloning:  # cloning needs cm-scale input differences resolved
            norm = workspace_normalisation(config.obs_layout)
            if norm is not None:
                self.spec = dataclasses.replace(self.spec, obs_shift=norm[0], obs_scale=norm[1])
        self.sac = SAC(self.spec, config.sac, config.device)
        self.env_options = ur5e_env_options(config.ur5e_perception, config.ur5e_randomize)
        if config.init_policy and start_weights:
            self._start_from(config.init_policy)
        self.bc = BehaviourCloning(self.sac)
        self.method: ContinualMethod = make_method(config, len(self.tasks))
        self.demos = demo_source(config)
        demo_rows = self.demos.transitions_bound(self.tasks) if self.demos.enabled else 0
        self.rows_per_task = (
            config.cloning_rows_per_task(demo_rows) if self.cloning else config.steps_per_task
        )
        self.buffer = self._buffer_for(self.method)
        # The sac learner keeps the current task's demonstrations apart from its own experience.
        self.demo_buffer: ReplayBuffer | None = None
        if config.learner == "sac" and self.demos.enabled:
            self.demo_buffer = ReplayBuffer(self.obs_dim, ACTION_DIM, demo_rows)
        self.rng = np.random.default_rng(config.seed)
        self.state = TrainerState(
            next_checkpoint=config.checkpoint_every, keep_first_task=keep_first_task
        )
        self.evaluator = Evaluator(
            self.tasks,
            config.obs_layout,
            config.eval_episodes,
            config.eval_deterministic_episodes,
            config.eval_workers,
            self.env_options,
        )
        self.env: ContinualWorldEnv | None = None
        self._stop_signal: str | None = None
        self._acc = _Accumulator()
        replay = config.replay
        self._kl_monitor: KlMonitor | None = None
        if replay.kl_monitor_every:
            self._kl_monitor = KlMonitor(
                replay.kl_monitor_every, replay.kl_monitor_states, replay.kl_direction,
                replay.kl_log_std_floor,
            )  # fmt: skip
        # The evaluation the workers are running while training goes on: its row, all but the
        # results; written when collected (before the next one, and before every checkpoint).
        self._pending: tuple[dict[str, Any], PendingEvaluation] | None = None
        # Metrics rows after this step are from the part a resumed run lost; `run` drops them
        # once it holds the run's lock (never while another process may still be writing).
        self._drop_metrics_after: int | None = None

    # ----------------------------------------------------------------------------- resume
    @classmethod
    def resume(
        cls,
        run: RunDir,
        progress: ProgressCallback | None = None,
        reference_aucs: list[float | None] | None = None,
        *,
        keep_first_task: bool = False,
    ) -> Trainer:
        """Rebuild a trainer from a run directory's latest checkpoint (`keep_first_task`: as
        the constructor's; a run started with it keeps it)."""
        checkpoint = run.resumable_checkpoint()
        trainer = cls(
            run.read_config(), run, progress, reference_aucs,
            start_weights=checkpoint is None, keep_first_task=keep_first_task,
        )  # fmt: skip
        if checkpoint is None:
            # Killed before the first checkpoint: start from scratch in the same directory.
            trainer._drop_metrics_after = 0
            return trainer
        saved = load_training_state(checkpoint, trainer.sac, trainer.buffer, trainer.method)
        trainer._restore_state(saved, checkpoint)
        trainer.state.keep_first_task |= keep_first_task
        trainer._drop_metrics_after = trainer.state.global_step
        if not trainer.state.finished:  # a finished run only rewrites its summary
            trainer.state.resumes.append({"step": trainer.state.global_step, **_code()})
        return trainer

    @classmethod
    def branch(
        cls,
        trunk: RunDir,
        config: TrainConfig,
        run: RunDir,
        progress: ProgressCallback | None = None,
        reference_aucs: list[float | None] | None = None,
    ) -> Trainer:
        """A new run of `config` in `run` (just created) that starts from the trunk run's
        first-task state: its method builds its memory of the first task and goes on, as it
        would have from scratch (continual/branching.py)."""
        from ecd_robot.continual.branching import check_branch

        checkpoint = check_branch(trunk, config)
        trainer = cls(config, run, progress, reference_aucs, start_weights=False)
        # The trunk's buffer may be smaller than the branch's (full keeps every task): load it
        # at its own size, then copy its rows to the same positions (the same batches follow).
        trunk_method = make_method(trunk.read_config(), len(trainer.tasks))
        trunk_buffer = trainer._buffer_for(trunk_method)
        saved = load_training_state(checkpoint, trainer.sac, trunk_buffer, trunk_method)
        if trunk_method.state_arrays()["finished"].size:
            raise CheckpointError(f"{checkpoint} is not a first task's state (a task has ended)")
        trainer.buffer.copy_from(trunk_buffer)
        trainer._restore_state(saved, checkpoint)
        trainer.state.keep_first_task = False
        # After the trunk's own resumes (the shared task's history), the branch and its code.
        trainer.state.resumes.append(
            {"step": trainer.state.global_step, "branched_from": str(trunk.path), **_code()}
        )
        # The shared task's evaluations are the branch's own (the same weights were evaluated).
        for row in trunk.read_metrics():
            if row["step"] <= trainer.state.global_step:
                run.append_metrics(row)
        return trainer

    def _buffer_for(self, method: ContinualMethod) -> ReplayBuffer:
        return ReplayBuffer(self.obs_dim, ACTION_DIM, method.buffer_capacity(self.rows_per_task))

    def _restore_state(self, saved: dict[str, Any], checkpoint: Any) -> None:
        """Counters, RNGs and accumulated statistics from a checkpoint's trainer.json."""
        try:
            self.state = TrainerState(**saved)
        except TypeError as exc:
            raise CheckpointError(f"{checkpoint / 'trainer.json'} is corrupt: {exc}") from exc
        self.rng.bit_generator.state = self.state.rng
        self._acc = _Accumulator(**self.state.accumulator)

    # ----------------------------------------------------------------------------- helpers
    def _start_from(self, ref: str) -> None:
        """The actor's weights from a trained policy (`continual.init_policy`)."""
        from ecd_robot.continual.init_policy import initial_actor_state
        from ecd_robot.policy import load_policy

        policy = load_policy(ref)
        state = initial_actor_state(
            policy.actor, policy.tasks, policy.meta.obs_layout, self.tasks,
            self.config.obs_layout, self.spec,
        )  # fmt: skip
        self.sac.actor.load_state_dict({k: v.to(self.config.device) for k, v in state.items()})

    def _context(self, index: int) -> TaskContext:
        return TaskContext(
            index, self.tasks[index], self.tasks, self.sac, self.buffer, self.rng, self.config
        )

    def _emit(self, event: str = "episode", message: str = "", success: list | None = None):
        if self.progress is None:
            return
        s = self.state
        elapsed = s.wall_time_s + (time.perf_counter() - self._t0)
        self.progress(
            Progress(
                task_index=s.task_index,
                task_name=self.tasks[min(s.task_index, len(self.tasks) - 1)],
                num_tasks=len(self.tasks),
                task_step=s.task_step,
                steps_per_task=self.config.steps_per_task,
                global_step=s.global_step,
                steps_per_s=(s.global_step - self._step0) / max(elapsed - self._wall0, 1e-9),
                last_success=success if success is not None else self._last_success,
                event=event,
                message=message,
            )
        )

    def _policy_meta(self) -> PolicyMeta:
        mean, std = identity_normalisation(self.obs_dim)
        return PolicyMeta(
            tasks=self.tasks,
            obs_layout=self.config.obs_layout,
            spec=self.spec,
            obs_mean=mean,
            obs_std=std,
            source=f"{self.run_dir.path} step {self.state.global_step}",
        )

    def _checkpoint(self, where: Path | None = None) -> None:
        """The full training state into `where` (default: checkpoints/latest, with policy.pt)."""
        self._collect_evaluation()  # a checkpoint's metrics hold every evaluation before it
        s = self.state
        s.rng = self.rng.bit_generator.state
        s.env_rng = self.env.rng_state() if self.env is not None else None
        s.accumulator = asdict(self._acc)
        s.wall_time_s += time.perf_counter() - self._t0
        self._t0 = time.perf_counter()
        staging = self.run_dir.checkpoints / ".latest.partial"
        save_training_state(staging, self.sac, self.buffer, self.method, asdict(s))
        if where is not None:
            self.run_dir.replace_dir(staging, where)
            return
        self.run_dir.replace_dir(staging, self.run_dir.latest)
        save_policy(self.run_dir.policy_path, self.sac.actor, self._policy_meta())

    def _evaluate(self) -> None:
        """Submit an evaluation of every task and go on training while the workers run it
        (issue 18: evaluation must not stall training); its row is written when collected."""
        self._collect_evaluation()
        s = self.state
        # Evaluation seeds depend on (run seed, evaluation index) only: resumption-proof.
        seed = episode_seed(self.config.seed, 7919, s.eval_index, 0)
        record = None
        if self.config.record_eval:
            record = self.run_dir.path / "recordings" / f"eval-{s.eval_index:03d}"
        pending = self.evaluator.submit(self.sac.actor, seed, record_dir=record)
        buffer_size_per_task = self.method.buffer_size_per_task()
        row: dict[str, Any] = {
            "step": s.global_step,
            "train_task": s.task_index,
            "train_task_name": self.tasks[s.task_index],
            "task_step": s.task_step,
            "eval_index": s.eval_index,
            "wall_time_s": round(s.wall_time_s + time.perf_counter() - self._t0, 3),
            # filled in when the evaluation is collected (`_collect_evaluation`)
            "success": None,
            "success_deterministic": None,
            "return": None,
            "alpha": self.sac.log_alpha.detach().exp().cpu().tolist(),
            ROW_BUFFER_SIZE_PER_TASK: [buffer_size_per_task.get(i) for i in range(len(self.tasks))],
            "memory_build_s": list(s.memory_build_s),
            "memory_stats": {str(k): v for k, v in self.method.memory_stats().items()},
            "train": self._acc.row(),
        }
        if self._kl_monitor is not None:
            row["memory_kl"] = self._kl_monitor.row()
        s.eval_index += 1
        self._acc = _Accumulator()
        self._pending = (row, pending)
        if self.config.eval_workers == 0:
            self._collect_evaluation()  # it ran here: nothing to overlap

    def _collect_evaluation(self) -> None:
        """Wait for the submitted evaluation (if any) and write its metrics row."""
        if self._pending is None:
            return
        row, pending = self._pending
        self._pending = None
        results = pending.results()
        row["success"] = [r.success for r in results]
        row["success_deterministic"] = [r.success_deterministic for r in results]
        row["return"] = [r.episode_return for r in results]
        self.run_dir.append_metrics(row)
        self._last_success = row["success"]
        self._emit("evaluation", success=row["success"])

    def _summary(self) -> dict[str, Any]:
        cfg = self.config
        summary = summarize(
            self.run_dir.read_metrics(),
            self.tasks,
            self.method.buffer_size_per_task(),
            self.reference_aucs,
            smoothing_window(cfg.steps_per_task, cfg.eval_every),
        )
        summary["method"] = self.config.method
        summary["learner"] = self.config.learner
        summary["steps_per_task"] = self.config.steps_per_task
        summary["seed"] = self.config.seed
        summary["memory_build_s"] = list(self.state.memory_build_s)
        summary["memory_stats"] = {str(k): v for k, v in self.method.memory_stats().items()}
        summary["finished"] = self.state.finished
        summary["resumes"] = list(self.state.resumes)
        return summary

    def _on_signal(self, signum: int, _frame: Any) -> None:
        if self._stop_signal is not None:
            raise KeyboardInterrupt  # a second signal: stop now, the last checkpoint stands
        self._stop_signal = signal.Signals(signum).name
        self._emit("message", f"{self._stop_signal}: finishing this episode, then checkpointing")

    # ----------------------------------------------------------------------------- main loop
    def run(self, stop_after_step: int | None = None) -> dict[str, Any]:
        """Train to the end (or until interrupted) and return the summary.

        `stop_after_step` requests a stop at the first episode boundary at or after that global
        step, exactly as Ctrl-C would (used by tests of resumption).
        """
        self._t0 = time.perf_counter()
        self._step0, self._wall0 = self.state.global_step, self.state.wall_time_s
        self._last_success: list[float] | None = None
        installed = {}
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                installed[sig] = signal.signal(sig, self._on_signal)
        except ValueError:
            pass  # not the main thread: no signal handling, the caller manages stopping
        try:
            with self.run_dir.exclusive():
                if self._drop_metrics_after is not None:
                    self.run_dir.truncate_metrics(self._drop_metrics_after)
                    self._drop_metrics_after = None
                while self.state.task_index < len(self.tasks):
                    self._run_task(stop_after_step)
                self.state.finished = True
                self._checkpoint()
                summary = self._summary()
                self.run_dir.write_summary(summary)
                return summary
        finally:
            for sig, handler in installed.items():
                signal.signal(sig, handler)
            self.evaluator.close()

    def _run_task(self, stop_after_step: int | None) -> None:
        cfg, sac_cfg, s = self.config, self.config.sac, self.state
        i = s.task_index
        name = self.tasks[i]
        ctx = self._context(i)
        starting = s.task_step == 0
        if starting:
            if self.method.resets_buffer_on_task_change:
                self.buffer.clear()
            if i > 0 and sac_cfg.reset_optimizer_on_task_change:
                self.sac.reset_optimizers()
            if i > 0 and sac_cfg.reset_critic_on_task_change:
                self.sac.reset_critics()
            self.method.on_task_start(ctx)
            self._emit("message", f"task {i + 1}/{len(self.tasks)}: {name}")
        if self.demos.enabled and (starting or self.demo_buffer is not None):
            # bc: into the replay buffer once (a resumed task has them in its checkpoint);
            # sac: the demo buffer is not checkpointed, it is refilled identically.
            self._load_demos(i, self.buffer if self.cloning else self.demo_buffer)
        if self.cloning:
            self._clone_task(ctx, stop_after_step)
        else:
            if starting and cfg.demo.bc_warm_start:
                self._emit("message", f"{cfg.demo.bc_warm_start} cloning steps on the demos")
                for _ in range(cfg.demo.bc_warm_start):
                    self.bc.update(self._demo_batch(sac_cfg.batch_size), self.method)
            self._interact_task(ctx, stop_after_step)
        self._finish_task(ctx, stop_after_step)

    def _load_demos(self, index: int, into: ReplayBuffer) -> None:
        data = self.demos.load(self.tasks[index], index)
        if into is self.demo_buffer:
            into.clear()
        # Cloning imitates the expert's own action by default; SAC learns from what was done.
        expert = self.cloning and self.config.demo.bc_labels == "expert"
        actions = data.labels if expert else data.action
        into.extend(vars(data), actions, index)
        self._emit(
            "message",
            f"{len(data):,} demonstration transitions of {self.tasks[index]} "
            f"({len(data.episode_success)} episodes, success {data.success_rate:.2f})",
        )

    def _demo_batch(self, n: int) -> Batch:
        """n rows of the current task's demonstrations (sac learner)."""
        assert self.demo_buffer is not None
        return self.demo_buffer.sample(self.rng, n, self.sac.device)

    def _clone_task(self, ctx: TaskContext, stop_after_step: int | None) -> None:
        """The bc learner: `steps_per_task` cloning steps on the task's demonstrations."""
        cfg, s = self.config, self.state
        if s.task_step == 0:
            s.aggregated = 0
        rounds = cfg.demo.dagger_rounds if cfg.learner == "dagger" else 0
        while s.task_step < cfg.steps_per_task:
            if s.aggregated < rounds and s.task_step >= (
                cfg.steps_per_task * (s.aggregated + 1) // (rounds + 1)
            ):
                self._aggregate(ctx)
            batch = self.method.sample_batch(ctx)
            try:
                progress = s.task_step / cfg.steps_per_task if cfg.demo.bc_cosine_lr else None
                stats = self.bc.update(batch, self.method, progress)
            except NonFiniteLossError as exc:
                self._save_nonfinite(exc)
            s.updates += 1
            self._acc.add_losses(stats.as_floats())
            self._monitor_memories()
            s.task_step += 1
            s.global_step += 1
            if s.global_step % cfg.eval_every == 0 or s.task_step == cfg.steps_per_task:
                self._evaluate()
            if s.task_step % BC_PROGRESS_EVERY == 0:
                self._emit()
            if s.task_step < cfg.steps_per_task:
                self._at_episode_boundary(stop_after_step)  # every step is one here

    def _aggregate(self, ctx: TaskContext) -> None:
        """One DAgger round: the current policy acts, the expert labels, the buffer grows."""
        from ecd_robot.envs.expert import expert_labelled_rollouts

        s, d = self.state, self.config.demo
        s.aggregated += 1
        seed = episode_seed(self.config.seed, DAGGER_SEED_STREAM, ctx.index, s.aggregated)
        generator = torch.Generator().manual_seed(seed)
        head = torch.tensor([ctx.index])
        layout = self.config.obs_layout

        @torch.no_grad()
        def current_policy(obs39: np.ndarray, _expert: np.ndarray) -> np.ndarray:
            obs = torch.from_numpy(project_observation(obs39, layout)).unsqueeze(0)
            action, _ = self.sac.actor.sample(obs, head, generator=generator)
            return action[0].numpy()

        arrays, success = expert_labelled_rollouts(
            ctx.name, d.dagger_episodes, current_policy, seed % 2**31, layout, self.env_options
        )
        labels = arrays["expert_action"]
        if self.config.demo.bc_labels == "executed":
            # Labelled as the demonstrations are: the expert's action with their action noise.
            rng = np.random.default_rng(seed)
            noise = rng.normal(scale=d.demo_noise, size=labels.shape) if d.demo_noise else 0.0
            labels = np.clip(labels + noise, -1.0, 1.0).astype(np.float32)
        self.buffer.extend(arrays, labels, ctx.index)
        self._emit(
            "message",
            f"dagger round {s.aggregated}/{d.dagger_rounds}: the policy succeeded in "
            f"{success.mean():.2f} of {d.dagger_episodes} episodes; {len(arrays['obs']):,} "
            "states labelled by the expert",
        )

    def _interact_task(self, ctx: TaskContext, stop_after_step: int | None) -> None:
        """The sac learner: `steps_per_task` environment steps with SAC updates."""
        cfg, sac_cfg, s = self.config, self.config.sac, self.state
        i = ctx.index
        self.env = make_task_env(
            ctx.name, seed=episode_seed(cfg.seed, 100_003, i, 0), obs_layout=cfg.obs_layout,
            options=self.env_options,
        )  # fmt: skip
        if s.task_step > 0 and s.env_rng is not None:
            self.env.set_rng_state(s.env_rng)

        obs: np.ndarray | None = None
        episode_return = 0.0
        while s.task_step < cfg.steps_per_task:
            if obs is None:
                obs = self.env.reset()
                episode_return = 0.0
            if s.task_step < sac_cfg.start_steps:
                head = self.method.exploration_head()
                if head is None:
                    action = self.rng.uniform(-1.0, 1.0, ACTION_DIM).astype(np.float32)
                else:
                    action = self.sac.act(obs, head)
            else:
                action = self.sac.act(obs, i)
            step = self.env.step(action)
            self.buffer.add(obs, action, step.reward, step.obs, step.terminated, i)
            obs = step.obs
            episode_return += step.reward
            s.task_step += 1
            s.global_step += 1
            if s.task_step >= sac_cfg.update_after and s.task_step % sac_cfg.update_every == 0:
                self._update(sac_cfg.update_every)
            if s.global_step % cfg.eval_every == 0 or s.task_step == cfg.steps_per_task:
                self._evaluate()
            if step.truncated or step.terminated or s.task_step == cfg.steps_per_task:
                self.env.end_episode()
                obs = None
                s.episodes += 1
                self._acc.episode_returns.append(episode_return)
                self._acc.episode_successes.append(float(self.env.episode_success))
                self._emit()
                if s.task_step < cfg.steps_per_task:
                    self._at_episode_boundary(stop_after_step)

    def _finish_task(self, ctx: TaskContext, stop_after_step: int | None) -> None:
        s = self.state
        i, name = ctx.index, ctx.name
        shared = self.run_dir.first_task_learned
        if i == 0 and s.keep_first_task and len(self.tasks) > 1 and not shared.is_dir():
            self._checkpoint(shared)  # before the method's end-of-task step: branches start here
        started = time.perf_counter()
        self.method.on_task_end(ctx)
        s.memory_build_s.append(round(time.perf_counter() - started, 3))
        memory = self.method.task_memory(i)
        if memory is not None:
            memory.save(self.run_dir.memory_path(i, name))
        save_policy(self.run_dir.task_policy_path(i, name), self.sac.actor, self._policy_meta())
        s.task_index += 1
        s.task_step = 0
        self.env = None
        self._schedule_next_checkpoint()  # this one stands in for a periodic one due by now
        self._checkpoint()
        self.run_dir.write_summary(self._summary())
        self._emit("task_end", f"task {i + 1}/{len(self.tasks)} done: {name}")
        if self._stop_signal is not None or (
            stop_after_step is not None and s.global_step >= stop_after_step
        ):
            self._raise_interrupted()

    def _at_episode_boundary(self, stop_after_step: int | None) -> None:
        s = self.state
        if self._stop_signal is not None or (
            stop_after_step is not None and s.global_step >= stop_after_step
        ):
            self._checkpoint()
            self._raise_interrupted()
        if s.global_step >= s.next_checkpoint:
            self._schedule_next_checkpoint()
            self._checkpoint()

    def _schedule_next_checkpoint(self) -> None:
        """The next periodic checkpoint: the first multiple of `checkpoint_every` after this step.
        Moved before a checkpoint is written, so that a run resumed from it keeps the schedule
        (otherwise it would write the same checkpoint again at its first boundary)."""
        s = self.state
        while s.next_checkpoint <= s.global_step:
            s.next_checkpoint += self.config.checkpoint_every

    def _raise_interrupted(self) -> None:
        reason = self._stop_signal or f"stop requested after step {self.state.global_step}"
        raise TrainingInterrupted(
            f"training interrupted ({reason}) at step {self.state.global_step}; checkpoint "
            f"written. Continue with: ecd train --resume {self.run_dir.path}"
        )

    def _update(self, count: int) -> None:
        ctx = self._context(self.state.task_index)
        demo_rows = 0
        if self.demo_buffer is not None:
            f = self.config.demo.demo_fraction
            demo_rows = round(self.method.batch_size() * f / (1.0 - f))
        for _ in range(count):
            batch = self.method.sample_batch(ctx)
            if demo_rows:
                batch = Batch.concat([batch, self._demo_batch(demo_rows)])
            try:
                stats = self.sac.update(batch, self.method)
            except NonFiniteLossError as exc:
                self._save_nonfinite(exc)
            self.state.updates += 1
            self._acc.add_losses(stats.as_floats())
            self._monitor_memories()

    def _monitor_memories(self) -> None:
        """`replay.kl_monitor_every`: each finished task's memory against its head."""
        monitor = self._kl_monitor
        if monitor is None or not monitor.due(self.state.updates):
            return
        finished = range(self.state.task_index)
        memories = [m for m in map(self.method.task_memory, finished) if m is not None]
        monitor.check(self.sac.actor, memories, self.sac.device)

    def _save_nonfinite(self, exc: NonFiniteLossError) -> None:
        """Keep the weights that produced a non-finite loss and raise, naming them."""
        self._collect_evaluation()  # the evaluation before it, of finite weights, is kept
        where = self.run_dir.checkpoints / f"nonfinite-step-{self.state.global_step}"
        where.mkdir(parents=True, exist_ok=True)
        torch.save({"sac": self.sac.state_dict()}, where / "state.pt")
        raise NonFiniteLossError(
            f"{exc} at step {self.state.global_step} (task {self.state.task_index}: "
            f"{self.tasks[self.state.task_index]}, update {self.state.updates}); the "
            f"offending weights are in {where}; the last resumable checkpoint is "
            f"{self.run_dir.latest}"
        ) from exc
