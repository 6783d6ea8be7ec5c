"""Full training state for exact resumption: written atomically, loaded without unpickling.

state.pt     SAC weights, targets, alphas, Adam state, torch RNG and, on a GPU, the CUDA RNG
             (torch.load weights_only)
buffer.npz   the replay buffer (np.load allow_pickle=False)
method.npz   the method's own arrays (memories, bookkeeping)
trainer.json counters, numpy RNG states, accumulated wall time
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ecd_robot.continual.methods import ContinualMethod
from ecd_robot.continual.run_dir import CHECKPOINT_FILES
from ecd_robot.errors import NPZ_DAMAGE, CheckpointError, one_line
from ecd_robot.rl.replay import ReplayBuffer
from ecd_robot.rl.sac import SAC


def save_training_state(
    directory: Path,
    sac: SAC,
    buffer: ReplayBuffer,
    method: ContinualMethod,
    trainer_state: dict[str, Any],
) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    blob = {"sac": sac.state_dict(), "torch_rng": torch.get_rng_state()}
    if sac.device.type == "cuda":  # sampling on the GPU draws from the device's own generator
        blob["cuda_rng"] = torch.cuda.get_rng_state(sac.device)
    torch.save(blob, directory / "state.pt")
    buffer.save(directory / "buffer.npz")
    np.savez(directory / "method.npz", **method.state_arrays())
    (directory / "trainer.json").write_text(json.dumps(trainer_state, indent=1))


def load_training_state(
    directory: Path, sac: SAC, buffer: ReplayBuffer, method: ContinualMethod
) -> dict[str, Any]:
    """Restore into the given objects; returns the trainer state. Errors name the bad file."""
    for name in CHECKPOINT_FILES:
        if not (directory / name).is_file():
            raise CheckpointError(f"checkpoint file {directory / name} is missing")
    try:
        blob = torch.load(directory / "state.pt", map_location=sac.device, weights_only=True)
        sac.load_state_dict(blob["sac"])
        torch.set_rng_state(blob["torch_rng"])
        if "cuda_rng" in blob and sac.device.type == "cuda":
            torch.cuda.set_rng_state(blob["cuda_rng"].cpu(), sac.device)
    except Exception as exc:  # corrupt zip, wrong keys or shapes: all mean a bad checkpoint
        raise CheckpointError(
            f"checkpoint file {directory / 'state.pt'} is corrupt: {one_line(exc)}"
        ) from exc
    buffer.load(directory / "buffer.npz")
    try:
        with np.load(directory / "method.npz", allow_pickle=False) as data:
            method.load_state_arrays({k: data[k] for k in data.files})
    except NPZ_DAMAGE as exc:
        raise CheckpointError(
            f"checkpoint file {directory / 'method.npz'} is corrupt: {exc}"
        ) from exc
    try:
        return json.loads((directory / "trainer.json").read_text())
    except json.JSONDecodeError as exc:
        raise CheckpointError(
            f"checkpoint file {directory / 'trainer.json'} is corrupt: {exc}"
        ) from exc
