"""`ecd robustness` (issue 20): the grid, its arithmetic, its report, and an interrupted grid that
continues where it stopped (and refuses to mix in another grid's cells)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.experiments.robustness import (
    DEFAULT_GRID,
    PERTURBATIONS,
    half_success_magnitude,
    parse_grid,
    plan_cells,
)


def test_grids_parse_and_bad_ones_are_refused():
    assert parse_grid("camera_position=2:5,dropout=0.5") == {
        "camera_position": (2.0, 5.0), "dropout": (0.5,),
    }  # fmt: skip
    assert parse_grid(None) == DEFAULT_GRID and set(DEFAULT_GRID) == set(PERTURBATIONS)
    with pytest.raises(UnknownNameError):
        parse_grid("wobble=1")
    with pytest.raises(ConfigError, match="needs magnitudes"):
        parse_grid("dropout=")
    with pytest.raises(ConfigError, match="not numbers"):
        parse_grid("dropout=0.1:x")
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        parse_grid("dropout=0.1:1.5")
    cells = plan_cells({"dropout": (0.1, 0.2)}, ("push-v3", "hammer-v3"))
    assert [c.perturbation for c in cells[:2]] == [None, None] and len(cells) == 6


def test_the_halving_magnitude_is_interpolated_between_tried_magnitudes():
    assert half_success_magnitude([5, 10, 20], [1.0, 0.6, 0.2], 1.0) == pytest.approx(12.5)
    # Between the nominal (1.0 at 0) and 0.4 at 5: 0.5 is reached at 5 * 0.5 / 0.6.
    assert half_success_magnitude([5, 10], [0.4, 0.0], 1.0) == pytest.approx(5 * 0.5 / 0.6)
    assert half_success_magnitude([5, 10], [0.9, 0.8], 1.0) is None
    assert half_success_magnitude([5], [0.0], 0.0) is None  # nothing to halve


def test_a_grid_writes_its_report_and_a_rerun_only_runs_what_is_missing(tmp_path):
    out = tmp_path / "report"
    common = ["robustness", "scripted", "--out", str(out), "--tasks", "push-v3",
              "--episodes", "1", "--workers", "0", "--ground-truth-calibration"]  # fmt: skip
    args = [*common, "--seed", "7000"]
    first = CliRunner().invoke(app, [*args, "--grid", "object_mass=0.5"])
    assert first.exit_code == 0, first.output
    assert first.output.count("success") >= 2  # the nominal and the one perturbed cell
    record = json.loads((out / "robustness.json").read_text())
    assert [c["perturbation"] for c in record["cells"]] == [None, "object_mass"]
    assert record["summary"]["nominal"] == {"push-v3": 1.0}
    assert (out / "robustness-object_mass.png").stat().st_size > 1000
    assert "| object_mass | 0.5 fraction |" in (out / "robustness.md").read_text()
    # A longer grid in the same directory runs only its new cell.
    again = CliRunner().invoke(app, [*args, "--grid", "object_mass=0.5,servo_lag=0.1"])
    assert again.exit_code == 0, again.output
    assert "[3/3] servo_lag=0.1 push-v3" in again.output and "[1/3]" not in again.output
    cells = [json.loads(line) for line in (out / "cells.jsonl").read_text().splitlines()]
    assert len(cells) == 3 and all(len(c["commit"]) == 40 for c in cells)
    # The report of what is finished, running nothing: a grid still to run shows its done part.
    partial = CliRunner().invoke(app, [*args, "--grid", "object_mass=0.5,friction=0.5",
                                       "--report-only"])  # fmt: skip
    assert partial.exit_code == 0, partial.output
    assert "friction=0.5" not in partial.output
    summary = json.loads((out / "robustness.json").read_text())["summary"]
    assert list(summary["perturbations"]) == ["object_mass"]
    # Other seeds would mix two grids: refused before any episode.
    other = CliRunner().invoke(app, [*common, "--seed", "1", "--grid", "object_mass=0.5"])
    assert other.exit_code != 0 and "another grid" in other.output


def test_a_grid_knows_its_cells_in_a_checkout_at_another_path(tmp_path):
    from ecd_robot.experiments.robustness import _identity, _load_done

    here = _identity("/here/policies/p/policy.pt", "ab" * 32, [5000, 5001], "rig")
    row = {"perturbation": None, "magnitude": 0.0, "task": "push-v3", "success": 1.0,
           "identity": {**here, "policy": "/elsewhere/policies/p/policy.pt"}}  # fmt: skip
    log = tmp_path / "cells.jsonl"
    log.write_text(json.dumps(row) + "\n")
    assert list(_load_done(log, here)) == [(None, 0.0, "push-v3")]
    for other in ({**here, "policy_sha256": "cd" * 32}, {**here, "seeds": [1, 2]},
                  {**here, "calibration": "ground truth"}):  # fmt: skip
        with pytest.raises(ConfigError, match="another grid"):
            _load_done(log, other)
    scripted = _identity("scripted", None, [5000, 5001], "rig")  # no weights: by name
    log.write_text(json.dumps({**row, "identity": scripted}) + "\n")
    assert list(_load_done(log, scripted)) == [(None, 0.0, "push-v3")]
    with pytest.raises(ConfigError, match="another grid"):
        _load_done(log, {**scripted, "policy": "other"})


def test_bad_requests_are_refused_before_any_episode(tmp_path):
    runner = CliRunner()
    a_file = tmp_path / "file"
    a_file.write_text("x")
    cases = {
        ("--out", str(a_file)): "is a file",
        ("--out", str(tmp_path / "r"), "--tasks", "reach-v3"): "reach-v3",
        ("--out", str(tmp_path / "r"), "--grid", "dropout=7"): r"[0, 1]",
        ("--out", str(tmp_path / "r"), "--episodes", "0"): "--episodes",
        (
            "--out",
            str(tmp_path / "r"),
            "--ground-truth-calibration",
            "--calibration",
            "c.yaml",
        ): "contradict",
    }
    for extra, message in cases.items():
        result = runner.invoke(app, ["robustness", "scripted", *extra])
        assert result.exit_code != 0 and message in result.output, (extra, result.output)
    assert not (tmp_path / "r" / "cells.jsonl").exists()


def test_ctrl_c_stops_a_grid_at_once_and_keeps_its_finished_cells(tmp_path):
    """Ctrl-C while a worker runs a cell: the grid stops (the cell in flight is dropped, not
    waited for), the finished cells stay, and the same command would continue from them."""
    import os
    import signal
    import subprocess
    import sys

    out = tmp_path / "grid"
    command = [sys.executable, "-m", "ecd_robot.cli", "robustness", "scripted", "--out", str(out),
               "--tasks", "push-v3", "--grid", "dropout=0.5", "--episodes", "3", "--workers", "1",
               "--ground-truth-calibration"]  # fmt: skip
    child = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        first = child.stdout.readline()  # the nominal cell, finished
        assert "[1/2] nominal push-v3" in first, first
        child.send_signal(signal.SIGINT)  # the dropout cell is running in the worker now
        rest, _ = child.communicate(timeout=60)  # a bound on hanging, not a speed target
    finally:
        child.kill()
    assert child.returncode != 0 and "Ctrl-C" in rest, rest
    cells = (out / "cells.jsonl").read_text().splitlines()
    assert len(cells) == 1 and json.loads(cells[0])["perturbation"] is None
