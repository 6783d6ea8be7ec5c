"""The policy checkpoint: the one contract between learning and everything that runs a policy.

A checkpoint holds the actor's weights, the task list (head order), the observation layout and
normalisation, and the action scale. It is a `torch.save` file of tensors, strings and numbers
only, so it loads with `weights_only=True` and never runs code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ecd_robot.errors import CheckpointError, ConfigError, UnknownNameError, one_line
from ecd_robot.outputs import replace_atomically
from ecd_robot.rl.network_constants import LEGACY_NETWORK
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec
from ecd_robot.world.frames import METAWORLD_ACTION_SCALE_M

FORMAT = "ecd-policy"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class PolicyMeta:
    """Everything besides weights that a runner needs to use the policy correctly."""

    tasks: tuple[str, ...]  # head order: head i acts for tasks[i]
    obs_layout: str
    spec: NetworkSpec
    obs_mean: tuple[float, ...]  # observations are normalised as (obs - mean) / std
    obs_std: tuple[float, ...]
    action_scale_m: float = METAWORLD_ACTION_SCALE_M
    source: str = ""  # run directory and step that produced it

    def to_json(self) -> str:
        data = dataclasses.asdict(self)
        return json.dumps(data, sort_keys=True)

    @staticmethod
    def from_json(text: str) -> PolicyMeta:
        data = json.loads(text)
        # A checkpoint saved before the network's constants were recorded was built with
        # torch's defaults; rebuilding it with today's would change what it computes.
        data["spec"] = NetworkSpec(**{**LEGACY_NETWORK, **data["spec"]})
        data["tasks"] = tuple(data["tasks"])
        data["obs_mean"] = tuple(data["obs_mean"])
        data["obs_std"] = tuple(data["obs_std"])
        return PolicyMeta(**data)


def identity_normalisation(obs_dim: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """SAC in Continual World trains on raw observations: mean 0, std 1."""
    return (0.0,) * obs_dim, (1.0,) * obs_dim


def save_policy(path: Path, actor: MultiHeadActor, meta: PolicyMeta) -> None:
    """Write a policy checkpoint atomically (a crash never leaves half a file)."""
    state = {k: v.detach().cpu() for k, v in actor.state_dict().items()}
    payload = {"format": FORMAT, "version": FORMAT_VERSION, "meta": meta.to_json(), "actor": state}
    replace_atomically(path, lambda tmp: torch.save(payload, tmp))


class Policy:
    """A loaded policy: `act(obs, task)` maps one observation to one action in [-1, 1]^4."""

    def __init__(
        self,
        actor: MultiHeadActor,
        meta: PolicyMeta,
        path: Path | None = None,
        sha256: str | None = None,
    ) -> None:
        self.actor = actor.eval()
        self.meta = meta
        self.path = path  # the file it was loaded from, and that file's SHA-256 (load_policy)
        self.sha256 = sha256
        self._mean = torch.tensor(meta.obs_mean, dtype=torch.float32)
        self._std = torch.tensor(meta.obs_std, dtype=torch.float32)

    @property
    def tasks(self) -> tuple[str, ...]:
        return self.meta.tasks

    def head_index(self, task: str | int) -> int:
        """The head for a task given by name (first occurrence) or by sequence position."""
        if isinstance(task, int):
            if not 0 <= task < len(self.tasks):
                raise ConfigError(f"task index {task} out of range 0..{len(self.tasks) - 1}")
            return task
        if task not in self.tasks:
            raise UnknownNameError("task", task, list(self.tasks))
        return self.tasks.index(task)

    @torch.no_grad()
    def gaussian(self, obs: torch.Tensor, head: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The pre-tanh (mu, log sigma) of raw observations, row i through head[i], normalised
        as the policy was trained."""
        return self.actor((obs - self._mean) / self._std, head)

    @torch.no_grad()
    def sample(self, obs: torch.Tensor, head: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """tanh(mu + sigma * noise) for a batch of raw observations, row i through head[i];
        a zero noise row is that row's deterministic action. Everything that runs a trained
        policy (`act`, `act_batch`, evaluation) goes through here, normalisation included."""
        mu, log_std = self.gaussian(obs, head)
        return torch.tanh(mu + log_std.exp() * noise)

    @torch.no_grad()
    def act_batch(
        self,
        obs: np.ndarray,
        task: str | int,
        stochastic: bool | torch.Tensor = False,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Actions (N, action_dim) for raw observations (N, obs_dim), all through one task's head.

        `stochastic`: False, every row's mean action (no noise is drawn); True, every row
        sampled; or an (N, 1) mask of 0/1, the noise of every row drawn and the rows of 0 made
        deterministic, so a sampled row's noise does not depend on which others are (how
        evaluation runs its stochastic and deterministic episodes in lockstep). The noise comes
        from `generator` (torch's global one when None). The observations are not checked:
        `act` checks what a user passes.
        """
        batch = torch.from_numpy(np.asarray(obs, dtype=np.float32))
        head = torch.full((batch.shape[0],), self.head_index(task), dtype=torch.long)
        shape = (batch.shape[0], self.meta.spec.action_dim)
        if stochastic is False:
            noise = torch.zeros(shape)
        else:
            noise = torch.randn(shape, generator=generator)
            if stochastic is not True:
                noise = noise * stochastic
        return self.sample(batch, head, noise).numpy()

    @torch.no_grad()
    def act(self, obs: np.ndarray, task: str | int, deterministic: bool = True) -> np.ndarray:
        """Action for one observation (or a batch, leading dimension first)."""
        obs = np.asarray(obs, dtype=np.float32)
        dim = self.meta.spec.obs_dim
        if obs.shape[-1] != dim or obs.ndim not in (1, 2):
            raise ConfigError(
                f"observation must have shape ({dim},) or (N, {dim}), got {obs.shape}"
            )
        if not np.all(np.isfinite(obs)):
            raise ConfigError("observation contains NaN or inf")
        out = self.act_batch(obs.reshape(-1, dim), task, stochastic=not deterministic)
        return out[0] if obs.ndim == 1 else out


POLICY_FILE = "policy.pt"
RELEASED_DIR = "policies"  # released policies: policies/NAME/{policy.pt, README.md}


def released_policies_dirs() -> list[Path]:
    """Where released policies are looked up by name: ./policies, then the source tree's."""
    here = Path.cwd() / RELEASED_DIR
    shipped = Path(__file__).resolve().parent.parent / RELEASED_DIR
    return [here] if here.resolve() == shipped.resolve() else [here, shipped]


def released_policy_names() -> list[str]:
    names = {
        p.name for d in released_policies_dirs() if d.is_dir() for p in d.iterdir()
        if (p / POLICY_FILE).is_file()
    }  # fmt: skip
    return sorted(names)


def resolve_policy(ref: str | Path, checkpoint: Path | None = None) -> Path:
    """The policy checkpoint a user means: one function for every command that runs a policy.

    `ref` may be a `policy.pt`, a run directory, a released policy folder (`policies/cw10-ecd`)
    or a released policy's bare name (`cw10-ecd`). `checkpoint` (a `policy.pt` or a
    `checkpoints/task-XX-NAME` directory) overrides the run's latest policy.
    """
    if checkpoint is not None:
        return resolve_policy(checkpoint)
    path = Path(ref)
    if path.is_file():
        return path
    if path.is_dir():
        if (path / POLICY_FILE).is_file():
            return path / POLICY_FILE
        raise CheckpointError(
            f"no policy checkpoint in {path}: expected {path / POLICY_FILE} (a run directory, a "
            "released policy folder or a policy.pt file)"
        )
    if len(path.parts) == 1:
        for directory in released_policies_dirs():
            if (directory / path / POLICY_FILE).is_file():
                return directory / path / POLICY_FILE
    released = ", ".join(released_policy_names()) or "none found"
    raise CheckpointError(
        f"no policy {ref!r}: not a policy.pt, a run directory or a released policy "
        f"(released: {released})"
    )


def load_policy(ref: str | Path, checkpoint: Path | None = None) -> Policy:
    """Load the policy a user means: anything `resolve_policy` takes (a policy.pt, a run
    directory, a released policy folder or its name; `checkpoint` overrides). The file is read
    once; its path and SHA-256 stay with the policy (`Policy.path`, `Policy.sha256`), for the
    records that say which policy ran. Errors name the file and what is wrong with it."""
    path = resolve_policy(ref, checkpoint)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise CheckpointError(f"policy checkpoint {path} cannot be read: {one_line(exc)}") from exc
    try:
        blob = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/corrupt files
        raise CheckpointError(
            f"policy checkpoint {path} is corrupt or not a checkpoint: {one_line(exc)}"
        ) from exc
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not an ecd policy checkpoint")
    if blob.get("version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path} has policy format version {blob.get('version')}; this ecd reads "
            f"version {FORMAT_VERSION}"
        )
    try:
        meta = PolicyMeta.from_json(blob["meta"])
        actor = MultiHeadActor(meta.spec)
        actor.load_state_dict(blob["actor"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"policy checkpoint {path} is inconsistent: {exc}") from exc
    return Policy(actor, meta, path=path, sha256=hashlib.sha256(data).hexdigest())
