"""MCAP recordings of rollouts: written off the loop, read back with CRCs checked, readable by the
mcap library's own reader, and damaged files opened as far as they go."""

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import record_scripted_episode
from mcap.reader import make_reader

from ecd_robot.recording import topics as T
from ecd_robot.recording.reader import RecordingError, load_episode
from ecd_robot.recording.writer import EpisodeRecorder


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[Path, object]:
    """One short scripted push episode through the whole pipeline, recorded."""
    return record_scripted_episode(tmp_path_factory.mktemp("recordings"), max_steps=12, seed=1)


def test_round_trip_gives_back_what_the_loop_saw(recorded):
    path, result = recorded
    episode = load_episode(path)
    assert not episode.problems
    times, observations = episode.observations()
    np.testing.assert_allclose(observations, np.array(result.observations), atol=1e-6)
    assert np.all(np.diff(times) > 0) and times[-1] - times[0] == pytest.approx(
        1.1, abs=0.01
    )  # 10 Hz
    joint_times, q = episode.joint_positions()
    assert q.shape == (12 * 50, 6) and np.allclose(np.diff(joint_times), 0.002, atol=1e-6)
    _, commands = episode.joint_commands()
    assert np.abs(commands - q).max() < 0.05  # what was sent, and the arm following it
    assert episode.actions()[1].shape == (12, 4)
    assert episode.image_count == 12 and episode.image(3).shape == (480, 640, 3)
    assert episode.outcome["steps"] == 12 and episode.outcome["messages_dropped"] == 0
    assert episode.episode_info["task"] == "push-v3" and episode.episode_info["seed"] == 1
    calibration = {k: json.loads(v) for k, v in episode.metadata[T.CALIBRATION_METADATA].items()}
    assert np.array(calibration["K"]).shape == (3, 3) and calibration["width"] == 640
    rules = {e["rule"] for e in episode.events()}
    assert rules == {e.rule for e in result.events}


def test_a_recording_says_what_code_and_which_limits_ran_it(recorded):
    from ecd_robot.control.control import ControlConfig
    from ecd_robot.control.safety import SafetyConfig

    info = load_episode(recorded[0]).episode_info
    assert len(info["git_commit"]) == 40 or info["git_commit"] == "unknown"
    assert info["versions"]["mujoco"] == "3.3.0" and info["dry_run"] is False
    assert info["safety_config"]["workspace_low"] == list(SafetyConfig().workspace_low)
    assert info["safety_config"]["max_tcp_speed"] == SafetyConfig().max_tcp_speed
    assert info["control_config"]["tcp_speed"] == ControlConfig().tcp_speed
    assert info["control_config"]["ik"]["rate_hz"] == ControlConfig().ik.rate_hz


def test_the_mcap_library_reads_it_with_crcs_and_a_correct_summary(recorded):
    path, _ = recorded
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}  # fmt: skip
        messages = sum(1 for _ in reader.iter_messages())
    assert counts[T.JOINT_STATES] == 600 and counts[T.IMAGE] == 12 and counts[T.TF] == 12
    assert summary.statistics.message_count == messages == sum(counts.values())
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    # Foxglove's own schemas, so Foxglove's panels and Rerun's importer take them as they are.
    for name in (
        "foxglove.FrameTransforms",
        "foxglove.CompressedImage",
        "foxglove.CameraCalibration",
        "foxglove.JointStates",
        "foxglove.PoseInFrame",
    ):
        assert schemas[name] == "protobuf"  # fmt: skip
    assert schemas["ecd.Observation"] == "jsonschema"


def test_a_truncated_file_opens_as_far_as_it_goes(recorded, tmp_path):
    path, _ = recorded
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    episode = load_episode(cut)
    assert episode.problems  # says what was not readable
    assert 0 < len(episode.observations()[0]) < 12


def test_corrupt_bytes_are_caught_by_the_crcs(recorded, tmp_path):
    path, _ = recorded
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    episode = load_episode(bad)
    assert episode.problems


@pytest.mark.parametrize(
    "tear",
    ["last 10 bytes missing", "4 KiB inverted mid-file"],
)
def test_a_torn_file_gives_what_it_can_with_its_problems(recorded, tmp_path, tear):
    """Issue 16's tears: each raised a struct or zstd error from inside the libraries. (Damage
    inside the first 256 KiB chunk leaves nothing to read: refused, as below.)"""
    path, _ = recorded
    data = bytearray(path.read_bytes())
    if tear == "last 10 bytes missing":
        data = data[:-10]
    else:
        middle = len(data) // 2
        data[middle : middle + 4096] = bytes(255 - b for b in data[middle : middle + 4096])
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(bytes(data))
    episode = load_episode(torn)
    assert episode.problems
    assert 0 < len(episode.observations()[0]) <= 12


def test_a_file_torn_before_its_first_record_is_refused_in_one_line(recorded, tmp_path):
    path, _ = recorded
    torn = tmp_path / "first-100-bytes.mcap"
    torn.write_bytes(path.read_bytes()[:100])
    with pytest.raises(RecordingError, match="not a readable MCAP") as refused:
        load_episode(torn)
    assert "\n" not in str(refused.value)


def test_not_mcap_another_version_and_a_missing_file_are_refused(tmp_path):
    with pytest.raises(RecordingError, match="no recording"):
        load_episode(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(RecordingError, match="not a readable MCAP"):
        load_episode(junk)
    old = tmp_path / "old.mcap"
    recorder = EpisodeRecorder(old, {})
    recorder.close()
    # Rewrite the version the way a future ecd would.
    newer = old.read_bytes().replace(
        json.dumps(T.FORMAT_VERSION).encode()[1:-1], b"9.0"
    )  # same length: the MCAP structure stays valid
    old.write_bytes(newer)
    with pytest.raises(RecordingError, match=r"9\.0"):
        load_episode(old)


def test_a_full_queue_drops_and_counts_instead_of_blocking(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "flood.mcap", {}, queue_size=4)
    image = np.zeros((480, 640, 3), np.uint8)
    for i in range(200):  # far faster than JPEG encoding can drain
        recorder.camera(i * 0.001, image, None)
    stats = recorder.close({"steps": 0})
    assert stats.dropped > 0 and stats.written + stats.dropped == 200
    episode = load_episode(tmp_path / "flood.mcap")
    assert episode.outcome["messages_dropped"] == stats.dropped
    assert episode.outcome["dropped_by_topic"] == {T.IMAGE: stats.dropped}
    assert episode.image_count == stats.written


def test_a_recording_without_images_still_loads(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "joints.mcap", {T.EPISODE_METADATA: {"task": "x"}})
    for i in range(10):
        recorder.joint_state(i * 0.002, np.zeros(6), np.zeros(6), None)
    recorder.close({"steps": 0})
    episode = load_episode(tmp_path / "joints.mcap")
    assert episode.image_count == 0 and episode.joint_positions()[1].shape == (10, 6)
    assert not episode.problems


def test_metaworld_evaluation_rollouts_are_recorded(tmp_path):
    from ecd_robot.continual.evaluation import Evaluator
    from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

    actor = MultiHeadActor(NetworkSpec(12, 4, 1, hidden_size=16, hidden_layers=2))
    evaluator = Evaluator(("window-close-v3",), "cw12", 1, 1, workers=0)
    [result] = evaluator.evaluate(actor, seed=3, record_dir=tmp_path)
    files = sorted(tmp_path.glob("*.mcap"))
    assert [f.name for f in files] == [
        "window-close-v3-deterministic-01.mcap", "window-close-v3-stochastic-00.mcap"
    ]  # fmt: skip
    episode = load_episode(files[1])
    assert not episode.problems and episode.episode_info["robot"] == "metaworld"
    _, observations = episode.observations()
    assert observations.shape == (200, 12) and episode.image_count == 100
    _, reward, success = episode.env_steps()
    assert episode.outcome["success"] == bool(result.success) == bool(success.any())
    assert episode.outcome["return"] == pytest.approx(reward.sum(), rel=1e-6)
