"""Red-team cases through the real CLI (issue 16): each gets one clear line, a non-zero exit, no
traceback, and nothing written or lost. Grow it whenever a new case is found.

Class 1, output paths: every command that writes checks its output before the work starts (a
directory given for a file, a file for a directory, a path under a file, a suffix the writer
would change), and a write that fails late keeps the results in a rescue file."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.outputs import OutputPathError, write_text_safely

ROOT = Path(__file__).resolve().parents[1]
FINISHED_RUN = ROOT / "results" / "cw10-dagger" / "method=ecd,seed=0"
RELEASED = ROOT / "policies" / "push-hammer-ecd"
JOG = ["robot", "jog", "--y", "0.3", "--z", "0.3"]
SIM_DEPLOY = ["deploy", "--sim", "--task", "push-v3", "--policy", "scripted"]


def _tree(path: Path) -> set[Path]:
    return set(path.rglob("*"))


def _refused(args: list[str], workdir: Path, *needles: str) -> str:
    """Run `ecd ARGS` in `workdir`; it must fail in one line naming `needles`, writing nothing."""
    before = _tree(workdir)
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    output = result.output.strip()
    assert result.exit_code != 0, output
    assert "Traceback" not in output, output
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    for needle in needles:
        assert needle in output, output
    assert _tree(workdir) == before, "a refused command wrote something"
    return output


@pytest.fixture
def places(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Path]:
    """A file, a directory, and a path that lies under the file."""
    monkeypatch.chdir(ROOT)  # calibration/ and policies/ resolve as for a user in the checkout
    file, directory = tmp_path / "a-file.txt", tmp_path / "a-dir"
    file.write_text("keep me\n")
    directory.mkdir()
    return {"root": tmp_path, "file": file, "dir": directory, "under": file / "x" / "out.json"}


def test_eval_refuses_an_output_under_a_file_before_any_episode(places):
    out = str(places["file"] / "table.json")
    text = _refused(
        ["eval", str(RELEASED), "--episodes", "1", "--out", out], places["root"], "a-file.txt"
    )
    assert "which is a file" in text


def test_eval_on_the_simulated_ur5e_refuses_a_directory_for_its_json(places):
    args = ["eval", "--robot", "ur5e-sim", "--policy", "scripted", "--tasks", "push-v3"]
    _refused([*args, "--out", str(places["dir"])], places["root"], "is a directory")
    _refused([*args, "--record", str(places["file"])], places["root"], "is a file")


def test_train_refuses_a_run_directory_that_is_a_file_or_under_one(places):
    base = ["train", "--sequence", "push-v3", "--steps-per-task", "100"]
    _refused([*base, "--out", str(places["file"])], places["root"], "is a file")
    _refused([*base, "--out", str(places["under"])], places["root"], "which is a file")


def test_plot_refuses_a_path_it_would_rename_and_one_under_a_file(places):
    base = ["plot", str(FINISHED_RUN)]
    _refused([*base, "--out", str(places["root"] / "curves")], places["root"], "must end in .png")
    _refused([*base, "--out", str(places["file"] / "c.png")], places["root"], "which is a file")


def test_report_and_markers_refuse_a_file_for_their_directory(places):
    _refused(
        ["report", str(FINISHED_RUN), "--out", str(places["file"])], places["root"], "is a file"
    )
    _refused(
        ["markers", "--task", "push-v3", "--out", str(places["file"])], places["root"], "is a file"
    )


def test_collect_distill_and_calibrate_refuse_an_output_under_a_file(places):
    under = str(places["file"] / "set.npz")
    _refused(["collect", "--task", "push-v3", "--out", under], places["root"], "which is a file")
    _refused(["distill", str(places["file"]), "--out", under], places["root"], "which is a file")
    calibration = str(places["file"] / "rig.yaml")
    _refused(["calibrate", "--sim", "--out", calibration], places["root"], "which is a file")


def test_deploy_demo_and_robot_check_refuse_their_outputs_before_running(places):
    deploy = SIM_DEPLOY
    _refused([*deploy, "--json", str(places["dir"])], places["root"], "--json", "is a directory")
    _refused([*deploy, "--record-dir", str(places["file"])], places["root"], "is a file")
    _refused(["demo", "--record-dir", str(places["file"])], places["root"], "is a file")
    _refused(["robot", "check", "--json", str(places["dir"])], places["root"], "is a directory")


def test_release_and_sweep_refuse_a_file_for_their_directory(places):
    release = ["release", str(RELEASED), "--name", "again", "--out", str(places["file"])]
    _refused(release, places["root"], "is a file")
    sweep = ["sweep", "--name", "s", "--grid", "seed=0", "--out", str(places["file"]), "--dry-run"]
    _refused(sweep, places["root"], "is a file")


def test_a_late_write_failure_keeps_the_results_and_says_where(tmp_path):
    # The directory checked before the work was replaced by a file meanwhile.
    blocker = tmp_path / "replaced-meanwhile"
    blocker.write_text("")
    with pytest.raises(OutputPathError) as refused:
        write_text_safely(blocker / "table.json", '{"success": 1.0}\n', "the evaluation")
    rescued = Path(str(refused.value).rsplit("saved in ", 1)[1])
    assert rescued.read_text() == '{"success": 1.0}\n'
    rescued.unlink()


# Class 2, numbers and flags: every numeric option has limits that say why, checked with the
# flags that contradict each other before any work (`ecd_robot/option_limits.py`).
def _numeric_options() -> list[tuple[str, str]]:
    """(command function, parameter) for every int or float option of every command."""
    import typing

    import typer

    def walk(group) -> list[tuple[str, str]]:
        found = []
        for command in group.commands.values():
            if hasattr(command, "commands"):
                found += walk(command)
                continue
            hints = typing.get_type_hints(command.callback)
            for name, hint in hints.items():
                kinds = set(typing.get_args(hint)) | {hint}
                if kinds & {int, float}:
                    found.append((command.callback.__name__, name))
        return found

    return walk(typer.main.get_command(app))


def test_every_numeric_option_has_limits():
    from ecd_robot.option_limits import NO_LIMITS, limit_for

    options = _numeric_options()
    assert len(options) > 20  # the walk found the commands' options
    unbounded = [
        f"{cmd} --{name}"
        for cmd, name in options
        if cmd not in NO_LIMITS and limit_for(cmd, name) is None
    ]
    assert not unbounded, unbounded


@pytest.mark.parametrize(
    "args, needles",
    [
        ([*JOG, "--x", "nan"], ["--x", "finite"]),  # was a traceback after connecting
        ([*JOG, "--x", "0.1", "--timeout", "-1"], ["--timeout", "> 0"]),
        (["eval", "--policy", "scripted", "--seed", "-1"], ["--seed", "unsigned"]),
        (["eval", str(RELEASED), "--workers", "100000"], ["--workers", "free memory"]),
        (["collect", "--task", "push-v3", "--episodes", "1000000000"], ["--episodes", "kB"]),
        (["distill", "x.npz", "--out", "d.npz", "--frechet-weight", "inf"], ["finite"]),
        (
            [*SIM_DEPLOY, "--policy-hz", "1000"],
            ["500 Hz"],
        ),
        (["calibrate", "--sim", "--views", "3"], ["--views", "6 views"]),
        ([*SIM_DEPLOY, "--press-limit", "0"], ["--press-limit", "> 0"]),
        ([*SIM_DEPLOY, "--press-limit", "500"], ["--press-limit", "150 N"]),
        (["view", str(FINISHED_RUN), "--port", "70000"], ["--port", "65,535"]),
    ],
)
def test_out_of_range_numbers_are_refused_before_any_work(places, args, needles):
    _refused(args, places["root"], *needles)


def test_a_batch_that_cannot_fit_in_memory_is_refused_before_the_run_exists(places):
    out = places["root"] / "run"
    args = ["train", "--sequence", "push-v3", "--batch-size", "1000000000", "--out", str(out)]
    _refused(args, places["root"], "sac.batch_size", "GiB free")  # was a MemoryError mid-run
    assert not out.exists()


def test_a_huge_marker_resolution_is_refused_before_its_directory_is_made(places):
    out = places["root"] / "sheets"
    _refused(["markers", "--task", "push-v3", "--dpi", "100000", "--out", str(out)],
             places["root"], "--dpi", "2,400")  # fmt: skip
    assert not out.exists()


@pytest.mark.parametrize(
    "args, needles",
    [
        ([*SIM_DEPLOY, "--ground-truth-calibration",
          "--calibration", "ecd_robot/world/calibration/scene_camera.yaml"],
         ["--calibration", "contradict"]),
        ([*SIM_DEPLOY, "--no-record", "--record-dir", "r"],
         ["--no-record", "--record-dir"]),
        ([*SIM_DEPLOY, "--live"], ["--live", "real arm"]),
        (["deploy", "--hardware", "--task", "push-v3", "--policy", "scripted",
          "--ground-truth-calibration"],
         ["no ground truth"]),
        ([*JOG, "--x", "0.1", "--live", "--dry-run"], ["--live", "--dry-run"]),
        ([*JOG, "--x", "0.1", "--live"], ["--robot-ip"]),
        (["train", "--sequence", "push-v3", "--log-std-min", "5", "--log-std-max", "-5"],
         ["log_std_min", "below"]),
        (["train", "--resume", "r", "--branch-from", "t"], ["--resume", "--branch-from"]),
        (["train", "--sequence", "push-v3", "--keep-first-task"],
         ["--keep-first-task", "one-task"]),
        (["train", "--branch-from", "nope", "--method", "pd"], ["nope is not a run directory"]),
        # Committed records have no checkpoints: nothing to branch from, and it says how to get it.
        (["train", "--branch-from", str(FINISHED_RUN), "--method", "pd"],
         ["no complete first-task state", "--keep-first-task"]),
        (["train", "--branch-from", str(FINISHED_RUN), "--method", "perfect_memory"],
         ["perfect_memory learns the first task unlike finetune"]),
    ],
)  # fmt: skip
def test_contradicting_flags_are_refused(places, args, needles):
    _refused(args, places["root"], *needles)


# Issue 20's inputs: UR5e task names, starting policies, perturbations, recordings. Each is one
# line naming what is wrong, before any episode runs or anything is written.
@pytest.mark.parametrize(
    "args, needles",
    [
        (["train", "--sequence", "ur5e:reach-v3"], ["ur5e:reach-v3", "ur5e:push-v3"]),
        (["train", "--sequence", "ur5e:push-v3", "--init-policy", "nope"], ["no policy 'nope'"]),
        (["train", "--sequence", "push-v3", "--ur5e-randomize", "dropout=0.1"], ["has none"]),
        (["eval", "--robot", "ur5e-sim", "--policy", "scripted", "--randomize", "shake=1"],
         ["shake", "camera_position"]),
        (["eval", "--robot", "ur5e-sim", "--policy", "scripted", "--randomize", "dropout=-1"],
         ["dropout", "[0, 1]"]),
        (["eval", "--robot", "ur5e-sim", "--policy", "scripted", "--randomize", "x.json"],
         ["no randomisation file"]),
        (["robustness", "scripted", "--out", "r", "--grid", "servo_lag=0.5"], ["[0.03, 0.2]"]),
        (["identify", "missing.mcap"], ["no recording at missing.mcap"]),
    ],
)  # fmt: skip
def test_sim_to_real_inputs_are_refused_before_any_episode(places, args, needles):
    _refused(args, places["root"], *needles)


# Class 3, silent peers: the robot's RTDE handshake and the viewer's server (viser binds in a
# thread, and waited forever for an address this machine does not have).
def test_the_viewer_refuses_an_address_it_cannot_listen_on(places):
    _refused(["view", str(FINISHED_RUN), "--host", "192.0.2.1"], places["root"], "192.0.2.1")
    _refused(["view", str(FINISHED_RUN), "--host", "no.such.host.invalid"], places["root"],
             "cannot listen on host")  # fmt: skip


def test_a_robot_that_accepts_but_never_speaks_rtde_is_named_within_the_bound(places):
    """The real ur_rtde behind `robot jog --robot-ip`: its constructor held the interpreter while it
    waited for the handshake, so this hung with no output and no Ctrl-C."""
    from rtde_double import RtdeHandshakePeer

    try:
        peer = RtdeHandshakePeer(None, port=30004)  # the port ur_rtde always uses
    except OSError:
        pytest.skip("127.0.0.1:30004 is in use here")
    with peer:
        jog = ["robot", "jog", "--x", "0", "--y", "0", "--z", "0", "--relative"]
        text = _refused([*jog, "--robot-ip", "127.0.0.1"], places["root"], "within 5 s")
    assert "RTDE 30004 answered" in text and "dashboard 29999 did not" in text


def test_ctrl_c_during_a_silent_handshake_stops_at_once(tmp_path):
    """SIGINT while the probe waits for the robot's answer: the command says so and exits 130,
    without waiting out the handshake's own timeout. The issue asks for 1 s (measured: 0.02 s);
    the check is against the deadline that an uninterruptible wait would reach, so that a busy
    host's scheduling cannot fail it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from rtde_double import RtdeHandshakePeer

    from ecd_robot.drivers.rtde_driver import HANDSHAKE_TIMEOUT_S

    try:
        peer = RtdeHandshakePeer(None, port=30004)
    except OSError:
        pytest.skip("127.0.0.1:30004 is in use here")
    jog = ["robot", "jog", "--x", "0", "--y", "0", "--z", "0", "--relative",
           "--robot-ip", "127.0.0.1"]  # fmt: skip
    with peer:
        command = [sys.executable, "-c", "from ecd_robot.cli import app; app()", *jog]
        # As a terminal's Ctrl-C finds it: a suite started in the background (`make test &`)
        # hands its children SIGINT ignored, and Python then installs no handler for it.
        default_sigint = lambda: signal.signal(signal.SIGINT, signal.SIG_DFL)  # noqa: E731
        process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE,
                                   stderr=subprocess.STDOUT, text=True,
                                   env=dict(os.environ, MUJOCO_GL="egl"),
                                   preexec_fn=default_sigint)  # fmt: skip
        try:
            deadline = time.monotonic() + 60
            while not peer.requests and time.monotonic() < deadline:  # the probe now waits
                time.sleep(0.05)
            assert peer.requests, "the probe never sent RTDE's request"
            # The request came about one poll (0.05 s) before this; a wait out would end at 5 s.
            handshake_deadline = time.monotonic() - 0.1 + HANDSHAKE_TIMEOUT_S
            process.send_signal(signal.SIGINT)
            said = process.stdout.readline()
            answered = time.monotonic()
            process.wait(timeout=30)
        finally:
            process.kill()
    assert "stopped (Ctrl-C)" in said and process.returncode == 130
    assert answered < handshake_deadline  # Ctrl-C broke the wait; it did not wait it out


def test_a_taken_port_moves_the_viewer_to_the_next_free_one():
    import socket

    from ecd_robot.viewer.app import free_port

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert free_port("127.0.0.1", port) > port


def test_a_viewer_server_that_never_starts_is_reported_within_its_timeout(monkeypatch):
    import threading

    from ecd_robot.errors import ConfigError
    from ecd_robot.viewer import app as viewer_app

    never = threading.Event()
    monkeypatch.setattr(viewer_app.viser, "ViserServer", lambda **_: never.wait())
    with pytest.raises(ConfigError, match=r"did not start .* within 0.3 s"):
        viewer_app.start_server("127.0.0.1", 0, timeout_s=0.3)
    never.set()


# Class 5, calibration sanity: a camera model no deployment can use is refused at load, naming
# what is wrong, before any episode.
def _calibration_with(tmp_path: Path, name: str, change) -> Path:
    import yaml

    shipped = ROOT / "ecd_robot" / "world" / "calibration" / "scene_camera.yaml"
    data = yaml.safe_load(shipped.read_text())
    change(data)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _set(data: dict, key: str, row: int, col: int, value: float) -> None:
    data[key][row][col] = value


@pytest.mark.parametrize(
    ("name", "change", "needle"),
    [
        ("nan-fx", lambda d: _set(d, "K", 0, 0, float("nan")), "NaN"),
        ("zero-focal", lambda d: (_set(d, "K", 0, 0, 0.0), _set(d, "K", 1, 1, 0.0)), "focal"),
        ("far", lambda d: _set(d, "T_base_cam", 0, 3, 5.0), "from the robot base"),
        ("not-rigid", lambda d: _set(d, "T_base_cam", 0, 0, 2.0), "not a rotation"),
        ("centre-off", lambda d: _set(d, "K", 0, 2, 9000.0), "principal point"),
    ],
)
def test_an_implausible_calibration_is_refused_before_any_episode(places, name, change, needle):
    bad = _calibration_with(places["root"], name, change)
    args = [*SIM_DEPLOY, "--no-record"]
    _refused([*args, "--calibration", str(bad)], places["root"], "implausible", needle)


def test_a_directory_given_as_the_calibration_is_refused(places):
    args = [*SIM_DEPLOY, "--no-record"]
    _refused([*args, "--calibration", str(places["dir"])], places["root"], "is a directory")


# Class 6, torn run files: a run's summary.json or metrics.jsonl cut by a kill, a buffer.npz cut
# short, are refused by name (never read as "unfinished" or "no memory"), and nothing is written.
@pytest.fixture
def torn_runs(places) -> dict[str, Path]:
    import shutil

    runs = {}
    for name in ("summary", "metrics"):
        runs[name] = places["root"] / f"torn-{name}"
        shutil.copytree(FINISHED_RUN, runs[name])
    (runs["summary"] / "summary.json").write_text('{"average_performance": 0.8')
    metrics = runs["metrics"] / "metrics.jsonl"
    metrics.write_bytes(metrics.read_bytes()[:-300])  # the last row cut mid-line
    return runs


def test_a_torn_summary_is_refused_by_name_by_every_reader(places, torn_runs):
    run = str(torn_runs["summary"])
    out = places["root"]
    _refused(["summary", run], out, "summary.json is unreadable or corrupt")  # was a traceback
    _refused(["report", run, "--out", str(out / "r")], out, "summary.json")  # was "unfinished"
    _refused(["release", run, "--name", "x", "--out", str(out / "p")], out, "summary.json")


def test_a_torn_metrics_file_is_refused_by_name(places, torn_runs):
    run = str(torn_runs["metrics"])
    _refused(["summary", run], places["root"], "metrics.jsonl line", "is corrupt")
    _refused(["plot", run, "--out", str(places["root"] / "c.png")], places["root"], "metrics.jsonl")


def test_the_viewer_lists_a_torn_run_as_a_problem_and_serves_the_rest(torn_runs):
    from ecd_robot.viewer.app import RolloutViewer

    viewer = RolloutViewer([torn_runs["metrics"], FINISHED_RUN], port=0)
    try:
        assert viewer.runs == [torn_runs["metrics"], FINISHED_RUN]
        assert list(viewer.problems) == [str(torn_runs["metrics"])]
        assert "is corrupt" in viewer.problems[str(torn_runs["metrics"])][0]
    finally:
        viewer.close()


@pytest.mark.parametrize("damage", ["cut", "not a zip"])
def test_a_damaged_buffer_is_refused_by_name(places, damage):
    import numpy as np

    buffer = places["root"] / "buffer.npz"
    np.savez(buffer, obs=np.zeros((100, 12)), action=np.zeros((100, 4)))
    data = buffer.read_bytes()
    buffer.write_bytes(data[: len(data) // 2] if damage == "cut" else b"PK\x03\x04junk")
    out = places["root"] / "d.npz"
    _refused(["distill", str(buffer), "--out", str(out)], places["root"], "buffer.npz is corrupt")


# Class 7, smaller cases.
@pytest.mark.skipif(__import__("torch").cuda.is_available(), reason="needs a machine without CUDA")
def test_train_on_a_missing_cuda_device_leaves_no_run_directory(places):
    out = places["root"] / "run"
    args = ["train", "--sequence", "push-v3", "--device", "cuda", "--out", str(out)]
    _refused(args, places["root"], "CUDA")
    assert not out.exists()  # so the same --out works once the device is there


def test_robot_check_refuses_a_negative_sample_count(places):
    _refused(["robot", "check", "--samples", "-1"], places["root"], "--samples")


def test_a_malformed_robot_address_is_named_in_one_line(places):
    jog = ["robot", "jog", "--x", "0", "--y", "0", "--z", "0", "--relative"]
    _refused([*jog, "--robot-ip", "not..a..host"], places["root"], "not an IP address or host name")


def test_a_file_that_is_not_a_checkpoint_is_refused_in_one_line(places):
    fake = places["root"] / "policy.pt"
    fake.write_text("not a checkpoint")
    _refused(["eval", str(fake)], places["root"], "corrupt or not a checkpoint")


def test_records_from_an_older_ecd_are_read_as_they_ran_by_the_sweep_and_the_report(tmp_path):
    """A committed run recorded before a config field existed (here: kl_direction) is still the
    same finished run for `ecd sweep` (not "another config", which would refuse the sweep or
    redo the run) and the same variant for `ecd report`."""
    import json
    import shutil

    records = tmp_path / "records"
    for name in ("seed=0,method=ecd", "seed=1,method=ecd"):
        shutil.copytree(ROOT / "results" / "rl2-50k" / name, records / name)
    path = records / "seed=0,method=ecd" / "config.json"
    record = json.loads(path.read_text())
    del record["config"]["replay"]["kl_direction"]
    path.write_text(json.dumps(record))
    sweep = CliRunner().invoke(
        app, ["sweep", str(ROOT / "configs" / "sweeps" / "rl2_50k.yaml"), "--records", str(records),
              "--out", str(tmp_path / "out"), "--dry-run"],
    )  # fmt: skip
    assert sweep.exit_code == 0, sweep.output
    assert "recorded  seed=0,method=ecd" in sweep.output
    report = CliRunner().invoke(app, ["report", str(records), "--out", str(tmp_path / "rep")])
    assert report.exit_code == 0, report.output
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "| ecd | 2 (handle-press-side-v3,window-close-v3) | 50,000 | 0,1 |" in text
