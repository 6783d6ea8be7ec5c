"""Red-team cases through the real CLI (issue 16): each gets one clear line, a non-zero exit, no
traceback, and nothing written or lost. Grow it whenever a new case is found.

Class 1, output paths: every command that writes checks its output before the work starts (a
directory given for a file, a file for a directory, a path under a file, a suffix the writer
would change), and a write that fails late keeps the results in a rescue file."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from cli import app
from ecd_robot.outputs import OutputPathError, write_text_safely

ROOT = Path(__file__).resolve().parents[1]
FINISHED_RUN = ROOT / "results" / "cw10-dagger" / "method=ecd,seed=0"
RELEASED = ROOT / "policies" / "push-hammer-ecd"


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
    deploy = ["deploy", "--sim", "--task", "push-v3", "--policy", "scripted"]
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


# Class 5, calibration sanity: a camera model no deployment can use is refused at load, naming
# what is wrong, before any episode.
def _calibration_with(tmp_path: Path, name: str, change) -> Path:
    import yaml

    data = yaml.safe_load((ROOT / "calibration" / "scene_camera.yaml").read_text())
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
    args = ["deploy", "--sim", "--task", "push-v3", "--policy", "scripted", "--no-record"]
    _refused([*args, "--calibration", str(bad)], places["root"], "implausible", needle)


def test_a_directory_given_as_the_calibration_is_refused(places):
    args = ["deploy", "--sim", "--task", "push-v3", "--policy", "scripted", "--no-record"]
    _refused([*args, "--calibration", str(places["dir"])], places["root"], "is a directory")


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
    _refused([*jog, "--host", "not..a..host"], places["root"], "not an IP address or host name")


def test_a_file_that_is_not_a_checkpoint_is_refused_in_one_line(places):
    fake = places["root"] / "policy.pt"
    fake.write_text("not a checkpoint")
    _refused(["eval", str(fake)], places["root"], "corrupt or not a checkpoint")
