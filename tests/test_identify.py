"""`ecd identify` (issue 20): on simulated recordings with known injected servo lag, command
latency and observation latency, each is recovered within 10%; its output drives the
simulation; recordings without what it needs are refused by name."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.sim import SimDeployment
from ecd_robot.errors import ConfigError
from ecd_robot.recording.writer import EpisodeRecorder
from ecd_robot.world.perturbations import parse_randomization

INJECTED = {"servo_lag": 0.1, "command_latency": 0.02, "observation_latency": 0.2}


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Two push episodes on the simulated UR5e with the injected timing, recorded to MCAP."""
    directory = tmp_path_factory.mktemp("identify")
    deployment = SimDeployment("push-v3", scripted_policy("push-v3"), max_steps=80,
                               stop_at_success=False, record_dir=directory,
                               randomize=INJECTED)  # fmt: skip
    paths = []
    try:
        for seed in (1, 2):
            deployment.run_episode(seed)
            paths.append(deployment.recording_path(seed))
    finally:
        deployment.close()
    return paths


def test_injected_timing_is_recovered_within_ten_percent(recordings, tmp_path):
    out = tmp_path / "identified.json"
    result = CliRunner().invoke(app, ["identify", *map(str, recordings), "--out", str(out)])
    assert result.exit_code == 0, result.output
    identified = json.loads(out.read_text())
    for name, value in INJECTED.items():
        estimate = identified["estimates"][name]
        assert estimate["value"] == pytest.approx(value, rel=0.1), (name, estimate)
        assert estimate["n"] == 2 and estimate["stderr"] >= 0
    fps = identified["estimates"]["camera_fps"]["value"]
    assert fps == pytest.approx(10.0, rel=1e-6)  # a frame per policy step
    # What it wrote is a randomisation the simulation reads as it is.
    assert parse_randomization(str(out)) == identified["randomize"]
    assert "--randomize" in result.output


def test_a_recording_without_the_needed_topics_is_refused_by_name(tmp_path):
    path = tmp_path / "events-only.mcap"
    recorder = EpisodeRecorder(path, {"ecd.episode": {"task": "push-v3"}})
    recorder.event(0.0, "note", "clear", "nothing but an event")
    recorder.close({"success": False})
    result = CliRunner().invoke(app, ["identify", str(path), "--out", str(tmp_path / "i.json")])
    assert result.exit_code != 0
    assert "/robot/joint_states" in result.output and "needs them" in result.output
    assert not (tmp_path / "i.json").exists()


def test_bad_randomisation_files_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="no randomisation file"):
        parse_randomization(str(tmp_path / "missing.json"))
    bad = tmp_path / "bad.json"
    bad.write_text('{"estimates": {}}')
    with pytest.raises(ConfigError, match="not a randomisation file"):
        parse_randomization(str(bad))
    bad.write_text('{"randomize": {"servo_lag": 5}}')
    with pytest.raises(ConfigError, match=r"\[0.03, 0.2\]"):
        parse_randomization(str(bad))
