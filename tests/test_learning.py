"""Evidence that SAC learns (slow: run with `pytest -m slow`; never part of the default run)."""

import pytest
from conftest import tiny_config

from ecd_robot.config import SACConfig
from ecd_robot.continual.run_dir import RunDir
from ecd_robot.continual.trainer import Trainer
from ecd_robot.envs import resolve_sequence


@pytest.mark.slow
def test_window_close_is_learned_with_the_default_sac(tmp_path):
    # Default Continual World SAC; window-close reached 1.0 by 30k steps in results/.
    config = tiny_config(
        sequence="single:window-close-v3",
        steps_per_task=60_000,
        eval_every=20_000,
        eval_episodes=10,
        checkpoint_every=60_000,
        sac=SACConfig(),
    )
    run = RunDir.create(tmp_path / "wc", config, resolve_sequence(config.sequence))
    Trainer(config, run).run()
    assert run.read_metrics()[-1]["success"][0] >= 0.8
