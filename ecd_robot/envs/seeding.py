"""Seeds of episodes, derived from the run seed: one function for every stream of a run.

Here, below both, because the demonstrations (envs) and the trainer and evaluation (continual)
draw from it: a seed depends only on its numbers, never on scheduling or on a resume.
"""

from __future__ import annotations

import numpy as np


def episode_seed(run_seed: int, eval_index: int, task_index: int, episode: int) -> int:
    """A 32-bit seed for (run seed, stream or evaluation index, task, episode)."""
    seq = np.random.SeedSequence([run_seed, eval_index, task_index, episode])
    return int(seq.generate_state(1)[0])
