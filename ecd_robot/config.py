"""Typed run configuration: the dataclasses are the single source of truth for every default.

A YAML/JSON file and CLI flags override fields; the resolved config is saved with every run
(`config.json`, together with the git commit and package versions).
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from ecd_robot.distill import KRR_REDUCTIONS, OFSS_RESET_EVERY
from ecd_robot.errors import ConfigError
from ecd_robot.rl.network_constants import INITS, LEGACY_NETWORK
from ecd_robot.rl.settings import UPDATE_BACKENDS, SACConfig


@dataclass
class ReplayConfig:
    """Memories of finished tasks and how they are replayed (methods pd, full, coreset, ...)."""

    memory_size: int = 1000  # transitions kept per finished task (paper: 1000; A-GEM: 10000)
    kl_weight: float = 1e4  # gamma of Eq. 10
    kl_direction: str = "old_new"  # KL(old || new) as the paper's Eq. 8; or new_old
    kl_log_std_floor: float = -5.0  # floor on the stored log sigma: keeps gamma=1e4 stable
    kl_batch_size: int = 128  # memory states per SAC update for the KL term
    # every N updates, each memory's KL on its first kl_monitor_states states, logged per task
    # in the evaluation rows (`memory_kl`); 0: off. Forward passes only: training is unchanged
    kl_monitor_every: int = 0
    kl_monitor_states: int = 1000  # (a memory smaller than this is measured whole)
    replay_batch_size: int = 128  # memory transitions mixed into SAC batches (icarl, critic replay)
    replay_to_critic: bool = False  # policy-distillation methods: also replay tuples to SAC
    herding_pool: int = 20_000  # candidates herding chooses from (cost is pool x size x 256)
    agem_memory_size: int = 10_000  # A-GEM's episodic memory per task (Continual World's value)
    frechet_weight: float = 1.0  # ecd: weight of the Frechet term (Eq. 5); pd_krr uses 0
    distill_iterations: int = 500  # pd_krr/ecd: outer steps of experience distillation
    distill_init: str = "random"  # pd_krr/ecd: random within the data bounds (paper) or subset
    # pd_krr/ecd: Eq. 1's KRR term as the paper writes it, half the sum over the task's rows
    # ("sum"), or half the mean ("mean", how runs before this field distilled)
    krr_reduction: str = "sum"
    state_pool: int = 300  # pd_krr/ecd: task resets searched when realising distilled states
    # clonex: deterministic episodes each earlier head runs on a new task, to pick the one that
    # explores it (sac learner); 0: explore uniformly at random, as every other method
    clonex_probe_episodes: int = 3
    # ofss: iterations one inner network trains through before a fresh one (distill/unrolled.py;
    # 1: a fresh network each iteration, as runs before this field distilled)
    ofss_reset_every: int = OFSS_RESET_EVERY


@dataclass
class DemoConfig:
    """Demonstrations that each task starts from (`--demos`, `--demos-dir`) and how they are used.

    Without demonstrations (`demos: 0`, no `demos_dir`) the paper's pure-RL protocol is untouched.
    """

    demos: int = 0  # expert episodes per task (scripted expert unless demos_dir; 0 = none / all)
    # `ecd collect` files, DIR/TASK.npz or DIR/TASK-*.npz (teleoperation in that format)
    demos_dir: str | None = None
    demo_noise: float = 0.1  # std of the Gaussian action noise of scripted demonstrations
    demo_cache: str = "data/demos"  # scripted demonstrations are collected once and kept here
    bc_kl_weight: float = 1.0  # the KL's weight for the bc learner (its loss is O(0.1), not SAC's)
    demo_fraction: float = 0.5  # sac learner: share of every batch drawn from the demos (RLPD)
    bc_warm_start: int = 0  # sac learner: behaviour-cloning steps on the demos before interaction
    # What cloning imitates on scripted demos: "executed" (the noisy action taken, as recorded
    # teleoperation has it) or "expert" (the noise-free action, DART-style). Measured on hammer
    # (bc, 50 demos, 3000 steps): executed 0.8-1.0 at the last three evaluations, expert 0.1-0.6.
    bc_labels: str = "executed"
    bc_cosine_lr: bool = True  # cloning learners: lr from sac.lr down to 0 over each task
    dagger_rounds: int = 4  # dagger learner: aggregation rounds per task (evenly spaced)
    dagger_episodes: int = 10  # dagger learner: episodes of the current policy per round


@dataclass
class RegularizationConfig:
    """The methods that protect the weights instead of replaying data: penalties that hold the
    actor's trunk near its values at the end of every finished task (`l2`, `ewc`), pruning
    (`packnet`) and gradient projection (`gpm`), with Continual World's / the papers' settings."""

    l2_coef: float = 1e5  # l2: coefficient of sum (theta - theta_old)^2, weights 1 per task
    ewc_coef: float = 1e4  # ewc: coefficient of sum F (theta - theta_old)^2
    fisher_batches: int = 10  # ewc: batches of the finished task's data the Fisher averages
    fisher_batch_size: int = 256
    # packnet: updates of the kept weights after pruning, as a share of steps_per_task
    # (Continual World: 1e5 retraining steps after 1e6 training steps)
    packnet_retrain_fraction: float = 0.1
    gpm_threshold: float = 0.97  # gpm: energy of a layer's inputs its basis keeps, task 0 ...
    gpm_threshold_step: float = 0.003  # ... rising by this per task (Saha et al.), capped at 1
    gpm_samples: int = 125  # gpm: states of the finished task whose activations are kept


LEARNERS = ("sac", "bc", "dagger")
BC_LABELS = ("expert", "executed")
CLONING_LEARNERS = ("bc", "dagger")  # learners whose steps are cloning steps on a demo buffer
KL_DIRECTIONS = ("old_new", "new_old")


@dataclass
class TrainConfig:
    """One continual run: which tasks, which method, how long, how it is evaluated and saved."""

    # cw10, cw20, single:TASK, or comma-separated task names: Meta-World v3 tasks, and
    # ur5e:TASK for the task on the UR5e model (deploy/ur5e_env.py)
    sequence: str = "cw10"
    method: str = "finetune"
    # How each task is learned: "sac" (interaction, the paper's protocol; with --demos the demos
    # fill half of every batch), "bc" (behaviour cloning of the task's head on its demos;
    # steps_per_task then counts gradient steps) or "dagger" (bc, plus rounds in which the
    # current policy acts and the scripted expert labels the states it reaches).
    learner: str = "sac"
    steps_per_task: int = 1_000_000
    seed: int = 0
    obs_layout: str = "cw12"  # cw12 (Continual World's 12-D) or full39
    eval_every: int = 20_000  # global env steps between evaluations of all tasks
    eval_episodes: int = 10  # stochastic episodes per task per evaluation
    eval_deterministic_episodes: int = 1
    eval_workers: int = 2  # evaluation processes; 0 evaluates in the training process
    record_eval: bool = False  # every evaluation episode to RUN/recordings/eval-NNN/ (slow)
    checkpoint_every: int = 100_000  # env steps; checkpoints also follow every task
    device: str = "cpu"  # cpu or cuda
    torch_threads: int = 1  # measured: one thread is fastest for the CW networks on 2 cores
    # A trained policy (run directory, policy.pt or released name) whose trunk, and each task's
    # own head (or its twin's on the other robot), start the run (continual/init_policy.py).
    init_policy: str | None = None
    # The ur5e: tasks' environments (deploy/ur5e_env.py): observations from the ground truth or
    # the rendered camera through ArUco, and perturbations NAME=MAG,... drawn every episode
    # (deploy/randomize.py) for training, demonstrations, DAgger and evaluation alike.
    ur5e_perception: str = "truth"
    ur5e_randomize: str = ""
    perfect_memory_batch_size: int = 512  # CW's reservoir runs replay with batch 512
    sac: SACConfig = field(default_factory=SACConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    demo: DemoConfig = field(default_factory=DemoConfig)
    reg: RegularizationConfig = field(default_factory=RegularizationConfig)

    def validate(self) -> None:
        """Raise ConfigError naming the first invalid field: types, ranges and choices, each
        field on its own. What a method needs of the other fields (and its name) is the
        method's own check: `continual.registry.check_train_config` runs both, before any work."""
        from ecd_robot.envs import observation_dim, resolve_sequence

        resolve_sequence(self.sequence)
        observation_dim(self.obs_layout)
        positive = {
            "steps_per_task": self.steps_per_task,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "checkpoint_every": self.checkpoint_every,
            "torch_threads": self.torch_threads,
            "perfect_memory_batch_size": self.perfect_memory_batch_size,
            "sac.hidden_size": self.sac.hidden_size,
            "sac.hidden_layers": self.sac.hidden_layers,
            "sac.batch_size": self.sac.batch_size,
            "sac.update_every": self.sac.update_every,
            "sac.replay_size": self.sac.replay_size,
            "replay.memory_size": self.replay.memory_size,
            "replay.kl_batch_size": self.replay.kl_batch_size,
            "replay.replay_batch_size": self.replay.replay_batch_size,
            "replay.herding_pool": self.replay.herding_pool,
            "replay.agem_memory_size": self.replay.agem_memory_size,
            "replay.distill_iterations": self.replay.distill_iterations,
            "replay.state_pool": self.replay.state_pool,
            "replay.ofss_reset_every": self.replay.ofss_reset_every,
            "reg.fisher_batches": self.reg.fisher_batches,
            "reg.fisher_batch_size": self.reg.fisher_batch_size,
            "reg.gpm_samples": self.reg.gpm_samples,
        }
        for name, value in positive.items():
            if value <= 0:
                raise ConfigError(f"{name} must be positive, got {value}")
        self._check_batch_memory()
        non_negative = {
            "eval_workers": self.eval_workers,
            "eval_deterministic_episodes": self.eval_deterministic_episodes,
            "sac.start_steps": self.sac.start_steps,
            "sac.update_after": self.sac.update_after,
            "replay.clonex_probe_episodes": self.replay.clonex_probe_episodes,
        }
        for name, value in non_negative.items():
            if value < 0:
                raise ConfigError(f"{name} must be zero or positive, got {value}")
        if not 0 < self.sac.lr < 1:
            raise ConfigError(f"sac.lr must be in (0, 1), got {self.sac.lr}")
        if not 0 <= self.sac.gamma < 1 or not 0 <= self.sac.polyak < 1:
            raise ConfigError("sac.gamma and sac.polyak must be in [0, 1)")
        if not self.sac.log_std_min < self.sac.log_std_max:  # the policy clamps into [min, max]
            raise ConfigError(
                f"sac.log_std_min ({self.sac.log_std_min}) must be below sac.log_std_max "
                f"({self.sac.log_std_max})"
            )
        if not 0 <= self.sac.leaky_slope < 1 or not 0 < self.sac.layer_norm_eps < 1:
            raise ConfigError(
                f"sac.leaky_slope must be in [0, 1) and sac.layer_norm_eps in (0, 1), got "
                f"{self.sac.leaky_slope} and {self.sac.layer_norm_eps}"
            )
        if self.sac.network_init not in INITS:
            raise ConfigError(
                f"sac.network_init must be one of {', '.join(INITS)}, got {self.sac.network_init!r}"
            )
        if self.sac.update_backend not in UPDATE_BACKENDS:
            raise ConfigError(
                f"sac.update_backend must be one of {', '.join(UPDATE_BACKENDS)}, "
                f"got {self.sac.update_backend!r}"
            )
        if self.replay.krr_reduction not in KRR_REDUCTIONS:
            raise ConfigError(
                f"replay.krr_reduction must be one of {', '.join(KRR_REDUCTIONS)}, "
                f"got {self.replay.krr_reduction!r}"
            )
        if self.replay.kl_direction not in KL_DIRECTIONS:
            raise ConfigError(
                f"replay.kl_direction must be one of {', '.join(KL_DIRECTIONS)}, "
                f"got {self.replay.kl_direction!r}"
            )
        if self.replay.frechet_weight < 0:
            raise ConfigError("replay.frechet_weight must be >= 0")
        if self.replay.kl_weight < 0:
            raise ConfigError(f"replay.kl_weight must be >= 0, got {self.replay.kl_weight}")
        if self.replay.kl_monitor_every < 0 or self.replay.kl_monitor_states < 1:
            raise ConfigError(
                "replay.kl_monitor_every must be >= 0 (0: off) and replay.kl_monitor_states "
                f">= 1, got {self.replay.kl_monitor_every} and {self.replay.kl_monitor_states}"
            )
        for name in ("l2_coef", "ewc_coef"):
            value = getattr(self.reg, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"reg.{name} must be a finite number >= 0, got {value}")
        if not 0 < self.reg.gpm_threshold <= 1:
            raise ConfigError(f"reg.gpm_threshold must be in (0, 1], got {self.reg.gpm_threshold}")
        if not 0 <= self.reg.gpm_threshold_step < 1:
            raise ConfigError(
                f"reg.gpm_threshold_step must be in [0, 1), got {self.reg.gpm_threshold_step}"
            )
        if not 0 <= self.reg.packnet_retrain_fraction <= 1:
            raise ConfigError(
                "reg.packnet_retrain_fraction must be in [0, 1], got "
                f"{self.reg.packnet_retrain_fraction}"
            )
        if self.device not in ("cpu", "cuda"):
            raise ConfigError(f"device must be cpu or cuda, got {self.device!r}")
        self._validate_demos(resolve_sequence(self.sequence))

    def _check_batch_memory(self) -> None:
        """Batch sizes whose per-update tensors cannot fit: refused with the estimate, before
        the run directory is made (a 1e9 batch was a MemoryError traceback mid-run)."""
        from ecd_robot.option_limits import GIB, available_memory

        # Per row of a batch: the activations and gradients of the actor, two critics and
        # their targets (about 16 hidden-wide float32 vectors per layer).
        row_bytes = 16 * 4 * self.sac.hidden_size * self.sac.hidden_layers
        free = available_memory()
        batches = {
            "sac.batch_size": self.sac.batch_size,
            "perfect_memory_batch_size": self.perfect_memory_batch_size,
            "replay.kl_batch_size": self.replay.kl_batch_size,
            "replay.replay_batch_size": self.replay.replay_batch_size,
        }
        for name, rows in batches.items():
            need = rows * row_bytes
            if need > free / 2:
                raise ConfigError(
                    f"{name} {rows:,} would need ~{need / GIB:,.1f} GiB per update for the "
                    f"networks alone; this machine has {free / GIB:.1f} GiB free"
                )

    def _validate_demos(self, tasks: tuple[str, ...]) -> None:
        """The learner and its demonstrations; files are read now, before anything is written."""
        from ecd_robot.envs.demos import demo_source, tasks_without_expert
        from ecd_robot.errors import UnknownNameError

        d = self.demo
        if self.learner not in LEARNERS:
            raise UnknownNameError("learner", self.learner, list(LEARNERS))
        if min(d.demos, d.bc_warm_start, d.dagger_rounds, d.dagger_episodes) < 0:
            raise ConfigError(
                "demo.demos, bc_warm_start, dagger_rounds and dagger_episodes must be >= 0"
            )
        if not d.demo_noise >= 0:  # NaN fails too
            raise ConfigError(f"demo.demo_noise must be >= 0, got {d.demo_noise}")
        if d.bc_labels not in BC_LABELS:
            raise UnknownNameError("demo.bc_labels value", d.bc_labels, list(BC_LABELS))
        if not d.bc_kl_weight >= 0:
            raise ConfigError(f"demo.bc_kl_weight must be >= 0, got {d.bc_kl_weight}")
        if not 0 <= d.demo_fraction < 1:
            raise ConfigError(f"demo.demo_fraction must be in [0, 1), got {d.demo_fraction}")
        source = demo_source(self)
        cloning = self.learner in CLONING_LEARNERS
        if not source.enabled:
            if cloning:
                raise ConfigError(
                    f"--learner {self.learner} learns from demonstrations: give --demos N "
                    "(scripted expert episodes per task) or --demos-dir DIR"
                )
            if d.bc_warm_start:
                raise ConfigError("--bc-warm-start needs demonstrations (--demos or --demos-dir)")
            return
        source.check(tasks)
        if self.learner == "dagger":
            missing = tasks_without_expert(tasks)
            if missing:
                raise ConfigError(
                    f"--learner dagger asks the scripted expert to label the policy's states; "
                    f"{', '.join(missing)} has none (use --learner bc)"
                )

    def cloning_rows_per_task(self, demo_rows: int) -> int:
        """The most rows a cloning learner's buffer gets from one task: its demonstrations plus,
        for dagger, every aggregation round's episodes (200 steps at most each)."""
        from ecd_robot.envs import EPISODE_STEPS

        if self.learner != "dagger":
            return demo_rows
        return demo_rows + self.demo.dagger_rounds * self.demo.dagger_episodes * EPISODE_STEPS

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Build from a (possibly partial) nested dict; unknown keys are an error naming them."""
        return apply_overrides(cls(), data)

    @classmethod
    def from_record(cls, data: dict[str, Any]) -> TrainConfig:
        """A run's recorded config (config.json, always complete when written). A field it
        lacks did not exist when the run started, so the run used that field's earlier
        behaviour (`RECORDED_BEFORE`), not today's default: a resumed run goes on as it began."""
        filled = {**data}
        for dotted, value in RECORDED_BEFORE.items():
            section, name = dotted.split(".")
            if name not in data.get(section, {}):
                filled[section] = {**filled.get(section, {}), name: value}
        return cls.from_dict(filled)


SECTIONS = ("sac", "replay", "demo", "reg")  # nested dataclass fields of TrainConfig

# Fields added after runs were recorded, with the behaviour those runs had (see from_record).
RECORDED_BEFORE = {
    "sac.leaky_slope": LEGACY_NETWORK["leaky_slope"],
    "sac.layer_norm_eps": LEGACY_NETWORK["layer_norm_eps"],
    "sac.network_init": LEGACY_NETWORK["init"],
    "replay.krr_reduction": "mean",
    "replay.ofss_reset_every": 1,
}


# The methods whose actor loss carries the policy-distillation KL (or, for clonex, its weight on a
# cloning loss), and those that keep a memory bank at all (the KL monitor reads every bank).
_KL_WEIGHTED = {"pd", "full", "coreset", "ecd", "pd_krr", "mtt", "ofss", "clonex"}
_MEMORY_BANKS = _KL_WEIGHTED | {"icarl", "agem"}

# Fields that only some methods read; every other method ignores them, so a difference in one is
# no difference between two runs of another method: not a variant in `ecd report`, not "another
# config" for `ecd sweep`'s records. A field not listed here counts for every method.
METHOD_ONLY_FIELDS: dict[str, frozenset[str]] = {
    key: frozenset(methods)
    for key, methods in {
        "replay.kl_weight": _KL_WEIGHTED,
        "demo.bc_kl_weight": _KL_WEIGHTED,
        "replay.kl_direction": _MEMORY_BANKS,
        "replay.kl_log_std_floor": _MEMORY_BANKS,
        "replay.memory_size": {"pd", "pd_krr", "ecd", "coreset", "icarl", "clonex", "mtt", "ofss"},
        "replay.clonex_probe_episodes": {"clonex"},
        "replay.frechet_weight": {"ecd"},
        "replay.distill_iterations": {"pd_krr", "ecd", "mtt", "ofss"},
        "replay.distill_init": {"pd_krr", "ecd", "mtt", "ofss"},
        "replay.krr_reduction": {"pd_krr", "ecd"},
        "replay.ofss_reset_every": {"ofss"},
        "replay.agem_memory_size": {"agem"},
        "reg.l2_coef": {"l2"},
        "reg.ewc_coef": {"ewc"},
        "reg.fisher_batches": {"ewc"},
        "reg.fisher_batch_size": {"ewc"},
        "reg.packnet_retrain_fraction": {"packnet"},
        "reg.gpm_threshold": {"gpm"},
        "reg.gpm_threshold_step": {"gpm"},
        "reg.gpm_samples": {"gpm"},
        "perfect_memory_batch_size": {"perfect_memory"},
    }.items()
}


def method_reads(method: str, dotted: str) -> bool:
    """Whether runs of `method` read the config field `dotted` ("section.name" or "name")."""
    return dotted not in METHOD_ONLY_FIELDS or method in METHOD_ONLY_FIELDS[dotted]


def _field_names(obj: Any) -> set[str]:
    return {f.name for f in dataclasses.fields(obj)}


def apply_overrides(config: TrainConfig, data: dict[str, Any]) -> TrainConfig:
    """Return a copy of `config` with the nested `data` written over it; unknown keys fail."""
    config = dataclasses.replace(
        config, **{name: dataclasses.replace(getattr(config, name)) for name in SECTIONS}
    )
    unknown = sorted(set(data) - _field_names(config))
    for name in SECTIONS:
        section = data.get(name, {})
        if not isinstance(section, dict):
            raise ConfigError(f"config field {name!r} must be a mapping")
        unknown += sorted(f"{name}.{k}" for k in set(section) - _field_names(getattr(config, name)))
    if unknown:
        raise ConfigError(f"unknown config field(s): {', '.join(unknown)}")
    for key, value in data.items():
        if key in SECTIONS:
            section = getattr(config, key)
            types = {f.name: str(f.type) for f in dataclasses.fields(section)}
            for sub, sub_value in value.items():
                setattr(section, sub, _coerce(f"{key}.{sub}", types[sub], sub_value))
        else:
            types = {f.name: str(f.type) for f in dataclasses.fields(config)}
            setattr(config, key, _coerce(key, types[key], value))
    return config


def _coerce(name: str, type_text: str, value: Any) -> Any:
    """Check a value against its field's type; YAML's string '1e4' is a float, 5.0 an int 5."""
    optional = type_text.endswith(" | None")
    kind = type_text.removesuffix(" | None")
    if value is None and optional:
        return None
    wrong = ConfigError(f"config field {name} must be {kind}, got {value!r}")
    if kind == "bool":
        if not isinstance(value, bool):
            raise wrong
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise wrong
        return value
    if isinstance(value, bool):
        raise wrong
    if isinstance(value, str):  # PyYAML reads 1e4 (no dot) as a string
        try:
            value = float(value)
        except ValueError:
            raise wrong from None
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise wrong
    if kind == "int":
        if value != int(value):
            raise wrong
        return int(value)
    return float(value)


def load_config_file(path: Path) -> dict[str, Any]:
    """Read a YAML or JSON config file into a nested dict (no code is executed)."""
    import yaml

    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML/JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a mapping of field names to values")
    return data


def provenance() -> dict[str, Any]:
    """Git commit and package versions, saved beside every resolved config."""
    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = bool(
            subprocess.run(
                ["git", "status", "--porcelain", "--untracked-files=no"],
                cwd=root,
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = "unknown", False
    versions = {}
    for package in ("ecd-robot", "metaworld", "mujoco", "torch", "numpy", "gymnasium"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = "not installed"
    return {"git_commit": commit, "git_dirty": dirty, "versions": versions}


def code_commit() -> str:
    """The short commit of the code that runs (the package's checkout, not the working
    directory's: a worktree run from elsewhere names its own), "-dirty" if it has changes."""
    record = provenance()
    return record["git_commit"][:7] + ("-dirty" if record["git_dirty"] else "")


def dumps(data: dict[str, Any]) -> str:
    return json.dumps(data, indent=2, sort_keys=True) + "\n"
