"""Methods that keep a memory of every finished task and replay it.

- `pd`: a uniform random 1000 per task + the KL policy distillation (the paper's "Random"/"PD");
- `pd_krr`: 1000 KRR-distilled pairs completed into tuples in the env + KL (no Frechet term);
- `ecd`: the same with the Frechet term (the paper's method);
- `mtt` / `ofss`: 1000 pairs distilled by unrolled training (trajectory matching / the real
  data's validation loss), completed and replayed as pd_krr;
- `full`: every transition of every old task + KL (the paper's upper bound);
- `coreset`: k-center greedy in standardised [s; a] space + KL;
- `icarl`: herding-selected exemplars (old policy's features), replayed in SAC batches;
- `agem`: A-GEM, 10k random transitions per task, gradient projection;
- `clonex`: 1000 random states per task with the old head's outputs, cloned (squared error),
  and exploration with the best earlier head (ClonEx-SAC).
"""

from __future__ import annotations

import json

import numpy as np
import torch

from ecd_robot.config import CLONING_LEARNERS, TrainConfig
from ecd_robot.continual.memory import MemoryBank, TaskMemory
from ecd_robot.continual.methods import ContinualMethod, TaskContext
from ecd_robot.distill.selection import herding, random_subset, select_memory
from ecd_robot.envs import resolve_sequence
from ecd_robot.envs.demos import demo_source
from ecd_robot.envs.task_names import metaworld_twin
from ecd_robot.errors import ConfigError
from ecd_robot.rl.policy_kl import KlTerm
from ecd_robot.rl.replay import Batch
from ecd_robot.rl.sac import SAC


class MemoryMethod(ContinualMethod):
    """Base: at each task end select transitions, store them with the old policy's Gaussian."""

    uses_kl = True  # add the policy-distillation KL to the actor loss
    replays_transitions = False  # mix memory transitions into SAC batches

    @classmethod
    def memory_size_for(cls, config: TrainConfig) -> int | None:
        """Transitions this method keeps of each finished task under `config`; None: all."""
        return config.replay.memory_size

    @classmethod
    def check_config(cls, config: TrainConfig) -> None:
        """Also: a task must be able to supply the memory. Checked now, not after a whole
        task; distillation also holds out 5% for validation."""
        super().check_config(config)
        kept = cls.memory_size_for(config)
        if kept is None:
            return
        if config.learner == "sac" and kept > 0.95 * config.steps_per_task:
            raise ConfigError(
                f"method {cls.name} keeps {kept} transitions per task, more than a task of "
                f"{config.steps_per_task} steps can supply (with 5% held out); lower "
                "--memory-size / --agem-memory-size or raise --steps-per-task"
            )
        source = demo_source(config)
        # A cloning run's tasks supply their demonstrations instead (a cloning learner without
        # any is refused by TrainConfig.validate).
        if config.learner not in CLONING_LEARNERS or not source.enabled:
            return
        bound = source.transitions_bound(resolve_sequence(config.sequence))
        supply = config.cloning_rows_per_task(bound)
        if kept > 0.95 * supply:
            raise ConfigError(
                f"method {cls.name} keeps {kept} transitions per task, more than the {supply} "
                "demonstration transitions of a task can supply (with 5% held out); lower "
                "--memory-size / --agem-memory-size or raise --demos"
            )

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        self.bank = MemoryBank()
        self.replay = config.replay
        # The trainer's generator, captured from the context in `sample_batch` (which precedes
        # every update, also after a resume) so memory sampling is part of the seeded stream.
        self._rng: np.random.Generator | None = None
        self.projections = 0  # A-GEM: updates whose gradient was projected

    def memory_size(self) -> int:
        """Transitions to keep of each finished task (`memory_size_for` this run's config)."""
        size = self.memory_size_for(self.config)
        if size is None:
            raise TypeError(f"method {self.name} keeps every transition: it has no memory size")
        return size

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        """Indices into the task's transitions (oldest first) to keep."""
        raise NotImplementedError

    def build(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> dict[str, np.ndarray]:
        """The (obs, action, next_obs, reward, done) to keep; default: a selected subset."""
        idx = self.select(arrays, ctx)
        return {k: arrays[k][idx] for k in ("obs", "action", "next_obs", "reward", "done")}

    def on_task_end(self, ctx: TaskContext) -> None:
        super().on_task_end(ctx)
        arrays = ctx.buffer.arrays()
        own = arrays["task"] == ctx.index  # perfect-memory style buffers could hold more
        kept = self.build({k: v[own] for k, v in arrays.items()}, ctx)
        obs = kept["obs"]
        with torch.no_grad():
            obs_t = torch.from_numpy(obs).to(ctx.sac.device)
            task_t = torch.full((len(obs),), ctx.index, dtype=torch.long, device=ctx.sac.device)
            mu, log_std = ctx.sac.actor(obs_t, task_t)
        self.bank.add(
            TaskMemory(
                task_index=ctx.index,
                task_name=ctx.name,
                obs=obs,
                action=kept["action"],
                next_obs=kept["next_obs"],
                reward=kept["reward"],
                done=kept["done"],
                mu_old=mu.cpu().numpy(),
                log_std_old=log_std.cpu().numpy(),
            )
        )

    def task_memory(self, index: int) -> TaskMemory | None:
        return next((m for m in self.bank.memories if m.task_index == index), None)

    def buffer_size_per_task(self) -> dict[int, int]:
        return {m.task_index: len(m) for m in self.bank.memories}

    def sample_batch(self, ctx: TaskContext) -> Batch:
        batch = super().sample_batch(ctx)
        if self.bank.memories and (self.replays_transitions or self.replay.replay_to_critic):
            old = self.bank.sample_batch(ctx.rng, self.replay.replay_batch_size, ctx.sac.device)
            batch = Batch.concat([batch, old])
        self._rng = ctx.rng
        return batch

    def actor_kl(self, sac: SAC, batch: Batch) -> KlTerm | None:
        """This update's KL term (memory rows sampled now), or None without memories."""
        weight = self.kl_weight()
        if not self.uses_kl or not self.bank.memories or weight == 0:
            return None
        rows = self.bank.sample(self._rng, self.replay.kl_batch_size, sac.device)
        return KlTerm(
            rows["obs"], rows["task"], rows["mu_old"], rows["log_std_old"],
            weight, self.replay.kl_direction, self.replay.kl_log_std_floor,
        )  # fmt: skip

    def kl_weight(self) -> float:
        """The KL's weight on the learner's scale: the paper's 1e4 against SAC's actor loss,
        `bc_kl_weight` (1) against a behaviour-cloning loss of O(0.1)."""
        if self.config.learner in CLONING_LEARNERS:
            return self.config.demo.bc_kl_weight
        return self.replay.kl_weight

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {**super().state_arrays(), **self.bank.state_arrays()}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        self.bank.load_state_arrays(arrays)


class PolicyDistillation(MemoryMethod):
    """`pd`: a uniform random subset per task, replayed through the KL (Table II "Random")."""

    name = "pd"

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        return random_subset(len(arrays["obs"]), self.memory_size(), ctx.rng)


class FullReplayDistillation(MemoryMethod):
    """`full`: every transition of every old task, replayed through the KL (the upper bound)."""

    name = "full"

    @classmethod
    def memory_size_for(cls, config: TrainConfig) -> int | None:
        return None  # every transition: nothing to check against the task's supply

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        return np.arange(len(arrays["obs"]))


class CoresetDistillation(MemoryMethod):
    """`coreset`: k-center greedy in standardised [s; a] space, replayed through the KL."""

    name = "coreset"

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        idx = select_memory("kcenter", arrays["obs"], arrays["action"], self.memory_size(), ctx.rng)
        return np.sort(idx)


class ICaRL(MemoryMethod):
    """`icarl`: herding in the old policy's feature space; exemplars replayed in SAC batches."""

    name = "icarl"
    uses_kl = False
    replays_transitions = True

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        n = len(arrays["obs"])
        # Herding costs pool x size x 256 per task: choose from a random pool of candidates.
        pool = random_subset(n, min(n, max(self.replay.herding_pool, self.memory_size())), ctx.rng)
        with torch.no_grad():
            obs = torch.from_numpy(arrays["obs"][pool]).to(ctx.sac.device)
            features = ctx.sac.actor.features(obs).cpu().numpy()
        return np.sort(pool[herding(features, self.memory_size())])


class DistilledMemory(MemoryMethod):
    """`ecd` (KRR + Frechet, the paper's method): distil the task's experience into
    `memory_size` synthetic pairs, complete them into MDP tuples in the env, replay with the KL.
    """

    name = "ecd"

    @classmethod
    def check_config(cls, config: TrainConfig) -> None:
        """Also: distilled states are completed into tuples in the env (`complete_tuples`),
        which sets the 12-D layout's state only."""
        if config.obs_layout != "cw12":
            raise ConfigError(
                f"method {cls.name} completes distilled states in the env, which works on the "
                "12-D cw12 layout only; use --obs-layout cw12"
            )
        super().check_config(config)

    def frechet_weight(self) -> float:
        return self.replay.frechet_weight

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        self.stats: dict[int, dict[str, float]] = {}

    def distill(self, arrays: dict[str, np.ndarray], seed: int):
        """The task's (obs, action) distilled: (DistilledSet, scalars about it for metrics)."""
        from ecd_robot.distill.experience import DistillConfig, distill_experience

        cfg = DistillConfig(
            size=self.memory_size(),
            frechet_weight=self.frechet_weight(),
            iterations=self.replay.distill_iterations,
            init=self.replay.distill_init,
            krr_reduction=self.replay.krr_reduction,
            leaky_slope=self.config.sac.leaky_slope,  # the kernels follow the policy trunk
            layer_norm_eps=self.config.sac.layer_norm_eps,
            seed=seed,
        )
        distilled = distill_experience(arrays["obs"], arrays["action"], cfg)
        log = distilled.log
        return distilled, {
            "krr_initial": log["initial"]["val_krr"],
            "krr_final": log["final"]["val_krr"],
            "frechet_initial": log["initial"]["val_frechet"],
            "frechet_final": log["final"]["val_frechet"],
        }

    def build(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> dict[str, np.ndarray]:
        from ecd_robot.envs.state_setting import complete_tuples

        seed = int(ctx.rng.integers(2**31))
        distilled, stats = self.distill(arrays, seed)
        # A UR5e task's distilled states are completed in its Meta-World twin: the same 12-D
        # observation, task and reward, on the Sawyer's dynamics (the UR5e scene cannot be set
        # to an arbitrary state); only the critic reads what completion adds.
        done = complete_tuples(
            metaworld_twin(ctx.name), distilled.obs, distilled.action, seed=seed,
            pool_size=self.replay.state_pool,
        )  # fmt: skip
        self.stats[ctx.index] = {
            **stats,
            "distill_s": distilled.log["seconds"],
            "realisation_error_median_m": float(np.median(done.error)),
            "fallbacks": done.fallbacks,
        }
        return {
            "obs": done.obs,
            "action": done.action,
            "next_obs": done.next_obs,
            "reward": done.reward,
            "done": done.done,
        }

    def memory_stats(self) -> dict[int, dict[str, float]]:
        return self.stats

    def state_arrays(self) -> dict[str, np.ndarray]:
        out = super().state_arrays()
        out["stats"] = np.str_(json.dumps({str(k): v for k, v in self.stats.items()}))
        return out

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        raw = json.loads(str(arrays["stats"])) if "stats" in arrays else {}
        self.stats = {int(k): v for k, v in raw.items()}


class KRRDistilledMemory(DistilledMemory):
    """`pd_krr`: KRR-distilled memory without the Frechet term (Table III's ablation)."""

    name = "pd_krr"

    def frechet_weight(self) -> float:
        return 0.0


class UnrolledDistilledMemory(DistilledMemory):
    """Base of `mtt` and `ofss`: the memory distilled by unrolled training of a cloned head
    (`distill/unrolled.py`, where each rule is written down), completed into tuples in the env
    and replayed through the KL, as `pd_krr`."""

    rule: str

    def distill(self, arrays: dict[str, np.ndarray], seed: int):
        from ecd_robot.distill.unrolled import UnrolledConfig, distill_unrolled

        sac = self.config.sac
        cfg = UnrolledConfig(
            rule=self.rule,
            size=self.memory_size(),
            iterations=self.replay.distill_iterations,
            init=self.replay.distill_init,
            width=sac.hidden_size,  # the inner network is the policy trunk
            depth=sac.hidden_layers,
            leaky_slope=sac.leaky_slope,
            layer_norm_eps=sac.layer_norm_eps,
            inner_reset_every=self.replay.ofss_reset_every,  # ofss's; mtt has no inner network
            seed=seed,
        )
        distilled = distill_unrolled(arrays["obs"], arrays["action"], cfg)
        log = distilled.log
        return distilled, {
            "val_mse_initial": log["initial"]["val_mse"],
            "val_mse_final": log["final"]["val_mse"],
            "best_iteration": log["best_iteration"],
        }


class TrajectoryMatchedMemory(UnrolledDistilledMemory):
    """`mtt`: the memory distilled by Matching Training Trajectories (Cazenavette et al.)."""

    name = "mtt"
    rule = "mtt"


class ValidationSynthesisedMemory(UnrolledDistilledMemory):
    """`ofss`: synthetic pairs optimised for the real data's loss of a network trained on them
    (our reading of the paper's one-line description; `distill/unrolled.py`)."""

    name = "ofss"
    rule = "ofss"


class AGEM(MemoryMethod):
    """`agem`: A-GEM. If the update's gradient opposes the memory's, project it (actor + critic)."""

    name = "agem"
    uses_kl = False

    @classmethod
    def memory_size_for(cls, config: TrainConfig) -> int | None:
        return config.replay.agem_memory_size

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        return random_subset(len(arrays["obs"]), self.memory_size(), ctx.rng)

    def adjust_gradients(self, sac: SAC, batch: Batch) -> None:
        if not self.bank.memories:
            return
        ref_batch = self.bank.sample_batch(self._rng, self.replay.replay_batch_size, sac.device)
        # The learner's own losses on the memory (SAC: actor and critic; BC: the cloning loss).
        terms = sac.loss_terms(ref_batch)
        params = [p for _, group in terms for p in group]
        ref_grads = [g for loss, group in terms for g in torch.autograd.grad(loss, group)]
        ref = torch.cat([g.reshape(-1) for g in ref_grads])
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        current = torch.cat([g.reshape(-1) for g in grads])
        dot = torch.dot(current, ref)
        if dot < 0:
            self.projections += 1
            projected = current - dot / torch.dot(ref, ref).clamp_min(1e-12) * ref
            offset = 0
            for p in params:
                n = p.numel()
                p.grad = projected[offset : offset + n].view_as(p).clone()
                offset += n


class ClonEx(MemoryMethod):
    """`clonex`: behaviour-cloning replay with exploration, in the spirit of ClonEx-SAC
    (Wolczyk et al., NeurIPS 2022). Two parts:

    - **Cloning the old policies.** Each finished task keeps `memory_size` uniform random
      states with its own head's outputs there; every later update adds the squared error of
      the new outputs against them, through the row's head: ||mu - mu_old||^2 +
      ||log sigma - log sigma_old||^2 per state, averaged over a batch of `kl_batch_size`
      memory rows, with the weight `pd`'s KL has on the same learner (`replay.kl_weight` under
      sac, `demo.bc_kl_weight` under cloning), so the two differ in the loss alone.
    - **Exploring with the best earlier policy.** At the start of each task after the first,
      every earlier head runs `clonex_probe_episodes` deterministic episodes of the new task;
      the most successful (then the highest return) acts, stochastically, in the sac learner's
      first `start_steps` steps instead of uniform random actions. The cloning learners do not
      explore (dagger's rounds run the current policy, as DAgger needs): there clonex is the
      cloning replay alone.

    How it differs from `pd`: pd's KL(old || new) weighs each state's mean error by the old
    policy's precision, 1/sigma_old^2, and its spread through the log-ratio of the sigmas, so
    states the old policy was sure about dominate; ClonEx's cloning loss weighs every state and
    both outputs alike. pd also explores uniformly at random.
    """

    name = "clonex"
    uses_kl = False

    def __init__(self, config: TrainConfig, num_tasks: int) -> None:
        super().__init__(config, num_tasks)
        self._explorer: int | None = None  # the current task's exploring head

    def select(self, arrays: dict[str, np.ndarray], ctx: TaskContext) -> np.ndarray:
        return random_subset(len(arrays["obs"]), self.memory_size(), ctx.rng)

    def actor_loss(self, sac: SAC, batch: Batch) -> torch.Tensor | None:
        weight = self.kl_weight()
        if not self.bank.memories or weight == 0:
            return None
        rows = self.bank.sample(self._rng, self.replay.kl_batch_size, sac.device)
        mu, log_std = sac.actor(rows["obs"], rows["task"])
        error = (mu - rows["mu_old"]).square() + (log_std - rows["log_std_old"]).square()
        return weight * error.sum(-1).mean()

    def on_task_start(self, ctx: TaskContext) -> None:
        super().on_task_start(ctx)
        self._explorer = None
        episodes = self.replay.clonex_probe_episodes
        if ctx.index == 0 or episodes == 0 or self.config.learner in CLONING_LEARNERS:
            return
        self._explorer = best_earlier_head(ctx, episodes)

    def exploration_head(self) -> int | None:
        return self._explorer

    def state_arrays(self) -> dict[str, np.ndarray]:
        explorer = -1 if self._explorer is None else self._explorer
        return {**super().state_arrays(), "explorer": np.asarray(explorer, dtype=np.int64)}

    def load_state_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        super().load_state_arrays(arrays)
        explorer = int(arrays.get("explorer", -1))
        self._explorer = None if explorer < 0 else explorer


PROBE_SEED_STREAM = 400_009  # apart from training, evaluation, demonstration and dagger seeds


def best_earlier_head(ctx: TaskContext, episodes: int) -> int:
    """The earlier head that does best on task `ctx.index` in `episodes` deterministic
    episodes: highest success, then highest return; ties go to the latest head."""
    from ecd_robot.continual.evaluation import EvalJob, run_job
    from ecd_robot.envs.seeding import episode_seed

    actor = ctx.sac.actor
    state = {k: v.detach().cpu().numpy() for k, v in actor.state_dict().items()}
    seed = episode_seed(ctx.config.seed, PROBE_SEED_STREAM, ctx.index, 0)
    scores = []
    for head in range(ctx.index):
        # Every head on the same start states of the new task (seeded by the task, not the
        # head), so the heads are compared on equal terms.
        job = EvalJob(ctx.tasks, head, ctx.name, ctx.config.obs_layout, 0, episodes, seed,
                      seed_index=ctx.index)  # fmt: skip
        result = run_job(actor.spec, state, job)
        scores.append((result.success_deterministic, result.episode_return, head))
    return max(scores)[2]


REPLAY_METHODS: tuple[type[MemoryMethod], ...] = (
    PolicyDistillation,
    KRRDistilledMemory,
    DistilledMemory,
    FullReplayDistillation,
    CoresetDistillation,
    ICaRL,
    TrajectoryMatchedMemory,
    ValidationSynthesisedMemory,
    AGEM,
    ClonEx,
)
