"""`ecd robot check` and `ecd robot jog` as users run them (simulated arm)."""

import json

from typer.testing import CliRunner

from ecd_robot.cli import app

runner = CliRunner()


def test_robot_check_reports_model_fk_ik_and_loop_timing(tmp_path):
    out = tmp_path / "check.json"
    result = runner.invoke(app, ["robot", "check", "--samples", "200", "--ik-targets", "10",
                                 "--json", str(out)])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "robot check passed" in result.output and "mjcf_vs_urdf_tcp" in result.output
    report = json.loads(out.read_text())
    assert report["ik"]["max_error_mm"] < 1.0
    assert report["loop"]["tcp_error_at_rest_mm"] < 2.0
    assert report["loop"]["timing"]["servo_path"]["p50_ms"] > 0


def test_jog_moves_the_simulated_tcp_and_reports_clipping():
    result = runner.invoke(app, ["robot", "jog", "--x", "0.0", "--y", "0.5", "--z", "-0.2"])
    assert result.exit_code == 0, result.output
    assert "moved" in result.output and "clip (workspace)" in result.output
    assert "error 0.0" in result.output  # sub-millimetre at the clipped goal


def test_jog_relative_and_dry_run():
    result = runner.invoke(app, ["robot", "jog", "--x", "0.05", "--y", "0", "--z", "0",
                                 "--relative", "--dry-run"])  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "dry run (nothing sent)" in result.output


def test_jog_rejects_a_nan_target_with_one_line():
    # Before the driver connects; with --dry-run this was a traceback (UnboundLocalError).
    for extra in ([], ["--dry-run"]):
        jog = ["robot", "jog", "--x", "nan", "--y", "0.5", "--z", "0.1", *extra]
        result = runner.invoke(app, jog)
        assert result.exit_code == 1
        assert "--x must be a finite number" in result.output
        assert "Traceback" not in result.output


def test_jog_to_an_unreachable_robot_is_a_clear_error():
    # Nothing listens on this port: the reachability probe refuses within its timeout.
    result = runner.invoke(app, ["robot", "jog", "--x", "0", "--y", "0.5", "--z", "0.1",
                                 "--robot-ip", "127.0.0.1"])  # fmt: skip
    assert result.exit_code == 1
    assert "127.0.0.1:30004" in result.output and "Traceback" not in result.output
