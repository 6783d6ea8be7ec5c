"""The `ecd` command line as users run it: real training and evaluation, one-line errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ecd_robot.cli import app

TINY = [
    "--sequence", "window-close-v3,faucet-close-v3",
    "--steps-per-task", "600",
    "--start-steps", "200",
    "--update-after", "200",
    "--hidden-size", "32",
    "--batch-size", "32",
    "--eval-every", "300",
    "--eval-episodes", "1",
    "--eval-workers", "0",
    "--checkpoint-every", "200",
    "--seed", "1",
]  # fmt: skip
runner = CliRunner()


def invoke(*args: str):
    return runner.invoke(app, list(args), catch_exceptions=False)


def assert_clean_error(result, *fragments: str) -> None:
    assert result.exit_code == 1, result.output
    assert "Traceback" not in result.output
    assert "error:" in result.output
    for fragment in fragments:
        assert fragment in result.output


def test_train_then_eval(tmp_path):
    out = tmp_path / "run"
    result = invoke("train", *TINY, "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "average performance" in result.output
    assert (out / "summary.json").is_file() and (out / "policy.pt").is_file()
    config = json.loads((out / "config.json").read_text())
    assert (
        config["config"]["steps_per_task"] == 600 and config["config"]["sac"]["hidden_size"] == 32
    )
    assert "git_commit" in config and config["versions"]["metaworld"] == "3.1.1"

    table = tmp_path / "eval.json"
    result = invoke("eval", str(out), "--episodes", "2", "--workers", "0", "--out", str(table))
    assert result.exit_code == 0, result.output
    assert "faucet-close-v3" in result.output and "mean success" in result.output
    record = json.loads(table.read_text())
    assert [t["task_name"] for t in record["tasks"]] == ["window-close-v3", "faucet-close-v3"]

    ckpt = out / "checkpoints" / "task-00-window-close-v3"
    result = invoke(
        "eval", str(out), "--checkpoint", str(ckpt), "--tasks", "window-close-v3",
        "--episodes", "1", "--workers", "0", "--out", str(table),
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert len(json.loads(table.read_text())["tasks"]) == 1

    result = invoke("train", "--resume", str(out))
    assert result.exit_code == 0 and "already finished" in result.output
    result = invoke("summary", str(out))
    assert result.exit_code == 0 and "average performance" in result.output
    result = invoke("plot", str(out))
    assert result.exit_code == 0
    png = (out / "success.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000


def test_bad_input_gets_one_line_errors(tmp_path):
    assert_clean_error(invoke("train", "--sequence", "hamer-v3"), "hamer-v3", "hammer-v3")
    assert_clean_error(invoke("train", "--method", "magic"), "magic", "finetune", "perfect_memory")
    assert_clean_error(invoke("train", "--steps-per-task", "0"), "steps_per_task")
    assert_clean_error(invoke("train", "--resume", str(tmp_path / "none")), "not a run directory")
    assert_clean_error(
        invoke("eval", str(tmp_path / "none")),
        "no policy",
        "not a policy.pt, a run directory or a released policy",
    )
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    assert_clean_error(invoke("eval", str(bad)), "bad.pt", "corrupt")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("steps_per_task: 100\nsac:\n  learning_rate: 0.1\n")
    assert_clean_error(invoke("train", "--config", str(cfg)), "sac.learning_rate")


def test_bad_demonstrations_are_one_line_errors_and_write_nothing(tmp_path):
    from ecd_robot.envs.expert import collect_expert_data

    out = tmp_path / "run"
    demos = tmp_path / "demos"
    demos.mkdir()
    collect_expert_data("push-v3", 1, obs_layout="cw12").save(demos / "faucet-close-v3.npz")
    cases = [
        (["--learner", "bc"], "learns from demonstrations: give --demos N"),
        (["--learner", "bc", "--demos", "0"], "learns from demonstrations"),
        (["--learner", "imitate", "--demos", "2"], "unknown learner 'imitate'"),
        (["--learner", "bc", "--demos-dir", str(tmp_path / "none")], "does not exist"),
        (["--learner", "bc", "--demos-dir", str(demos)], "no demonstrations for window-close-v3"),
        (["--sequence", "faucet-close-v3", "--learner", "bc", "--demos-dir", str(demos)],
         "holds task 'push-v3', not faucet-close-v3"),
        (["--learner", "bc", "--demos", "2", "--demo-noise", "nan"], "demo_noise"),
    ]  # fmt: skip
    for flags, message in cases:
        assert_clean_error(invoke("train", *TINY, *flags, "--out", str(out)), message)
        assert not out.exists(), flags


def test_resume_refuses_contradicting_settings(tmp_path):
    out = tmp_path / "run"
    (tmp_path / "run").mkdir()
    args = [a for a in TINY]
    result = subprocess.run(
        [sys.executable, "-m", "ecd_robot.cli", "train", *args, "--out", str(out),
         "--steps-per-task", "600"],
        capture_output=True, text=True, cwd=Path(__file__).parent.parent, timeout=300,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    clash = invoke("train", "--resume", str(out), "--seed", "7")
    assert_clean_error(clash, "--seed 7", "run has 1")
    same = invoke("train", "--resume", str(out), "--seed", "1")
    assert same.exit_code == 0


def test_sigterm_checkpoints_and_resume_finishes(tmp_path):
    out = tmp_path / "run"
    args = [*TINY, "--steps-per-task", "1500", "--out", str(out)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "ecd_robot.cli", "train", *args],
        cwd=Path(__file__).parent.parent,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    deadline = time.time() + 240
    while not (out / "metrics.jsonl").is_file() and time.time() < deadline:
        time.sleep(0.2)  # the first evaluation (step 300) shows training is under way
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 130, stderr
    assert "--resume" in stderr and "Traceback" not in stderr
    trainer_json = json.loads((out / "checkpoints" / "latest" / "trainer.json").read_text())
    assert 0 < trainer_json["global_step"] < 3000 and not trainer_json["finished"]

    result = invoke("train", "--resume", str(out))
    assert result.exit_code == 0, result.output
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    steps = [r["step"] for r in rows]
    assert steps == sorted(set(steps)) and steps[-1] == 3000  # no duplicated or lost rows


@pytest.mark.parametrize(
    "command",
    [
        "train",
        "eval",
        "summary",
        "plot",
        "collect",
        "distill",
        "tasks",
        "calibrate",
        "deploy",
        "view",
        "markers",
        "robot check",
        "robot jog",
        "robot emulate",
        "sweep",
        "report",
        "robustness",
        "identify",
    ],
)
def test_help_for_every_command(command):
    result = invoke(*command.split(), "--help")
    assert result.exit_code == 0 and "Usage" in result.output


def test_tasks_lists_the_ur5e_tasks_too():
    result = invoke("tasks")
    assert result.exit_code == 0 and "ur5e:push-v3" in result.output


@pytest.mark.parametrize("path", sorted(Path(__file__).parent.parent.glob("configs/*.yaml")))
def test_shipped_configs_are_valid(path):
    from ecd_robot.config import TrainConfig, apply_overrides, load_config_file
    from ecd_robot.continual.registry import check_train_config

    check_train_config(apply_overrides(TrainConfig(), load_config_file(path)))


def test_collect_expert_data(tmp_path):
    from ecd_robot.envs.expert import ExpertDataset

    out = tmp_path / "wc.npz"
    result = invoke("collect", "--task", "window-close-v3", "--episodes", "2", "--out", str(out))
    assert result.exit_code == 0, result.output
    data = ExpertDataset.load(out)
    assert len(data) == 400 and data.obs.shape == (400, 12) and data.success_rate == 1.0
    assert data.meta["task"] == "window-close-v3" and data.episode.max() == 1
    np.testing.assert_array_equal(data.obs[1:200], data.next_obs[:199])  # consecutive steps
    again = invoke("collect", "--task", "window-close-v3", "--episodes", "1", "--out", str(out))
    assert_clean_error(again, "exists")
    assert_clean_error(invoke("collect", "--task", "nope-v3"), "nope-v3")


def test_distill_an_expert_dataset(tmp_path):
    from ecd_robot.distill.experience import DistilledSet

    data = tmp_path / "wc.npz"
    assert (
        invoke(
            "collect", "--task", "window-close-v3", "--episodes", "3", "--out", str(data)
        ).exit_code
        == 0
    )
    out = tmp_path / "d.npz"
    result = invoke("distill", str(data), "--out", str(out), "--size", "40", "--iterations", "20")
    assert result.exit_code == 0, result.output
    assert "held-out KRR" in result.output
    distilled = DistilledSet.load(out)
    assert distilled.obs.shape == (40, 12) and distilled.action.shape == (40, 4)
    assert distilled.log["source"] == str(data)
    mtt = invoke("distill", str(data), "--out", str(tmp_path / "m.npz"), "--size", "40",
                 "--iterations", "5", "--rule", "mtt")  # fmt: skip
    assert mtt.exit_code == 0, mtt.output
    assert "by mtt" in mtt.output and DistilledSet.load(tmp_path / "m.npz").obs.shape == (40, 12)
    assert_clean_error(
        invoke("distill", str(data), "--out", str(tmp_path / "k.npz"), "--rule", "kip"),
        "unknown distillation rule 'kip'",
    )
    assert_clean_error(
        invoke(
            "distill",
            str(data),
            "--out",
            str(tmp_path / "f.npz"),
            "--rule",
            "ofss",
            "--frechet-weight",
            "2",
        ),
        "belong to --rule krr",
    )
    ofss = invoke("distill", str(data), "--out", str(tmp_path / "o.npz"), "--size", "40",
                  "--iterations", "4", "--rule", "ofss", "--ofss-reset-every", "2")  # fmt: skip
    assert ofss.exit_code == 0, ofss.output
    assert DistilledSet.load(tmp_path / "o.npz").log["config"]["inner_reset_every"] == 2
    assert_clean_error(
        invoke("distill", str(data), "--out", str(tmp_path / "r.npz"), "--ofss-reset-every", "2"),
        "belongs to --rule ofss",
    )
    too_big = invoke("distill", str(data), "--out", str(tmp_path / "x.npz"), "--size", "5000")
    assert_clean_error(too_big, "5000", "smaller --size")
    assert_clean_error(
        invoke("distill", str(tmp_path / "none.npz"), "--out", str(tmp_path / "y.npz")),
        "does not exist",
    )
