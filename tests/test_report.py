"""`ecd report` from synthetic run directories, checked against hand-computed metrics."""

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ecd_robot.cli import app
from ecd_robot.config import TrainConfig, apply_overrides
from ecd_robot.errors import ConfigError, RunDirectoryError
from ecd_robot.experiments.report import build_report
from ecd_robot.experiments.stats import bootstrap_ci

TASKS = ["window-close-v3", "faucet-close-v3"]

# Five evaluations per task window; success of (task 0, task 1) at each.
# Seed 0: task 0 learned then forgotten, task 1 learned.
SEED0 = [(0, 0), (0.5, 0), (1, 0), (1, 0), (1, 0), (0.5, 0), (0, 0), (0, 1), (0, 1), (0, 1)]
# Seed 1: task 0 learned and kept, task 1 half learned.
SEED1 = [(0, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0), (1, 0.5), (1, 0.5)]
# Hand-computed (Continual World's definitions):
#   seed 0: average = mean(mean(.5,0,0,0,0), mean(0,0,1,1,1)) = (0.1 + 0.6) / 2 = 0.35
#           forgetting = mean(mean(0,.5,1,1,1) - 0.1, 0.6 - 0.6) = (0.6 + 0) / 2 = 0.30
#   seed 1: average = (1.0 + 0.2) / 2 = 0.6; forgetting = ((0.8 - 1.0) + (0.2 - 0.2)) / 2 = -0.1


def write_run(
    path: Path, method, seed, success, kept=None, sequence=None, pad=45, memory_stats=None,
    resumes=None, **fields,
):  # fmt: skip
    """A finished run dir whose task windows hold `pad` zero evaluations, then `success`.

    With pad=45 a window holds 50 evaluations, Continual World's density, so K = 5.
    """
    sequence = sequence or ",".join(TASKS)
    tasks = sequence.removeprefix("single:").split(",")
    per_window = len(success) // len(tasks)
    config = apply_overrides(
        TrainConfig(), {"sequence": sequence, "method": method, "seed": seed,
                        "steps_per_task": 100 * (pad + per_window), "eval_every": 100, **fields}
    )  # fmt: skip
    path.mkdir(parents=True)
    record = {"config": config.to_dict(), "tasks": tasks, "git_commit": "abcdef0123",
              "git_dirty": False, "versions": {"metaworld": "3.1.1"}}  # fmt: skip
    (path / "config.json").write_text(json.dumps(record))
    windows = [success[i * per_window : (i + 1) * per_window] for i in range(len(tasks))]
    evaluations = [
        (task, values)
        for task, window in enumerate(windows)
        for values in [(0.0,) * len(tasks)] * pad + list(window)
    ]
    with (path / "metrics.jsonl").open("w") as f:
        for k, (task, values) in enumerate(evaluations):
            row = {"step": 100 * (k + 1), "train_task": task, "success": list(values),
                   "kept_per_task": kept, "wall_time_s": 60.0 * (k + 1)}  # fmt: skip
            f.write(json.dumps(row) + "\n")
    summary = {"finished": True, **({"memory_stats": memory_stats} if memory_stats else {}),
               "resumes": resumes or []}  # fmt: skip
    (path / "summary.json").write_text(json.dumps(summary))
    return path


@pytest.fixture
def sweep(tmp_path):
    root = tmp_path / "sweep" / "runs"
    for seed, success in ((0, SEED0), (1, SEED1)):
        write_run(root / f"finetune-{seed}", "finetune", seed, success, kept=[None, None])
        write_run(root / f"pd-{seed}", "pd", seed, success[::-1], kept=[1000, None])
        write_run(root / f"ecd-{seed}", "ecd", seed, success, kept=[1000, 1000])
        write_run(root / f"full-{seed}", "full", seed, success, kept=[500, 500])
    return tmp_path / "sweep"


def read_csv(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as f:
        return {row["method"]: row for row in csv.DictReader(f)}


def test_bootstrap_interval_of_two_seeds_spans_them():
    # Resampling 2 seeds: the mean is x0 or x1 with probability 1/4 each (> 5%): [min, max].
    e = bootstrap_ci([0.35, 0.6])
    assert (e.mean, e.low, e.high, e.n) == (pytest.approx(0.475), 0.35, 0.6, 2)


def test_bootstrap_interval_hand_computed_for_three_seeds():
    # [0, 0, 1]: the resampled mean is k/3, k ~ Binomial(3, 1/3). P(k=0) = 8/27 > 5%, so the
    # 5th percentile is 0; P(k=3) = 1/27 < 5% < P(k>=2) = 7/27, so the 95th is 2/3.
    e = bootstrap_ci([0.0, 0.0, 1.0])
    assert e.low == 0.0 and e.high == pytest.approx(2 / 3) and e.mean == pytest.approx(1 / 3)
    # The same seed gives the same interval; a constant sample has none; NaNs are left out.
    assert bootstrap_ci([0.2, 0.9, 0.4, 0.7]) == bootstrap_ci([0.2, 0.9, 0.4, 0.7])
    const = bootstrap_ci([0.5, 0.5, 0.5])
    assert (const.low, const.high) == (0.5, 0.5)
    assert bootstrap_ci([0.4, float("nan")]).n == 1
    assert np.isnan(bootstrap_ci([]).mean)


def test_bootstrap_interval_matches_the_normal_approximation_for_many_seeds():
    values = np.random.default_rng(1).normal(0.5, 0.1, size=400)
    e = bootstrap_ci(values)
    half = 1.645 * values.std(ddof=0) / np.sqrt(values.size)
    assert e.low == pytest.approx(values.mean() - half, abs=0.002)
    assert e.high == pytest.approx(values.mean() + half, abs=0.002)


def test_tables_match_hand_computed_metrics(sweep, tmp_path):
    report = build_report([sweep], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    ft = rows["finetune"]
    assert float(ft["average_success"]) == pytest.approx((0.35 + 0.6) / 2)
    assert float(ft["average_success_ci_low"]) == pytest.approx(0.35)
    assert float(ft["average_success_ci_high"]) == pytest.approx(0.6)
    assert float(ft["forgetting"]) == pytest.approx((0.3 - 0.1) / 2)
    assert float(ft["forgetting_ci_low"]) == pytest.approx(-0.1)
    assert float(ft["forgetting_ci_high"]) == pytest.approx(0.3)
    assert ft["seeds"] == "0 1" and ft["forward_transfer"] == ""
    # Per-task buffer size: the mean over finished tasks of what the method kept.
    assert float(rows["ecd"]["buffer_size_per_task"]) == 1000
    assert float(rows["full"]["buffer_size_per_task"]) == 500
    assert float(ft["buffer_size_per_task"]) == 0
    # The paper's tables pick their methods and rename them.
    assert set(read_csv(tmp_path / "report" / "table-ii.csv")) == {"Random", "Ours", "Full"}
    table_iii = read_csv(tmp_path / "report" / "table-iii.csv")
    assert list(table_iii) == ["PD", "PD+KRR+FID"]  # pd_krr was not run
    assert list(read_csv(tmp_path / "report" / "table-i.csv")) == ["Finetune", "Ours (ECD)", "Full"]
    text = (tmp_path / "report" / "report.md").read_text()
    assert "Reduced scale" in text and "5,000 steps per task" in text and "K = 5 here" in text
    assert "| finetune | 0.47 [0.35, 0.60] | 0 | — | 0.10 [-0.10, 0.30] | 0,1 |" in text
    assert "abcdef0" in text and "3.1.1" in text
    assert report.files[0].name == "report.md"


def test_what_methods_keep_instead_of_transitions_is_reported_in_its_units(tmp_path):
    """GPM's basis and EWC's penalty are run totals (the last task's figure); PackNet's owner
    bytes are each task's share (their sum); a seed mean over the runs."""
    root = tmp_path / "runs"
    gpm = [{"0": {"basis_floats": 100.0, "basis_fill": 0.1}, "1": {"basis_floats": 300.0}},
           {"0": {"basis_floats": 200.0}, "1": {"basis_floats": 500.0}}]  # fmt: skip
    for seed, stats in enumerate(gpm):
        write_run(root / f"gpm-{seed}", "gpm", seed, SEED0, kept=[0, 0], memory_stats=stats)
    packnet = {"0": {"owned_weights": 60.0}, "1": {"owned_weights": 40.0}}
    write_run(root / "packnet", "packnet", 0, SEED0, kept=[0, 0], memory_stats=packnet)
    ewc = {"0": {"regularizer_floats": 80.0}, "1": {"regularizer_floats": 80.0}}
    write_run(root / "ewc", "ewc", 0, SEED0, kept=[0, 0], memory_stats=ewc)
    write_run(root / "ecd", "ecd", 0, SEED0, kept=[1000, 1000], memory_stats={"0": {"krr": 1.0}})
    build_report([root], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert rows["gpm"]["kept_besides_transitions"] == "400 basis floats"  # (300 + 500) / 2
    assert rows["packnet"]["kept_besides_transitions"] == "100 owner bytes"
    assert rows["ewc"]["kept_besides_transitions"] == "80 penalty floats"
    assert rows["ecd"]["kept_besides_transitions"] == "—"
    assert float(rows["gpm"]["buffer_size_per_task"]) == 0
    text = (tmp_path / "report" / "report.md").read_text()
    assert "| 0 | 400 basis floats |" in text and "also kept (run's end)" in text


def test_a_run_resumed_by_other_code_names_both_commits(tmp_path):
    resumes = [{"step": 500, "git_commit": "abcdef0123", "git_dirty": False},
               {"step": 900, "git_commit": "1234567890", "git_dirty": True}]  # fmt: skip
    write_run(tmp_path / "runs" / "ecd", "ecd", 0, SEED0, kept=[1000, 1000], resumes=resumes)
    build_report([tmp_path / "runs"], tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "abcdef0→1234567+dirty" in text  # the first resume ran the starting code


def test_figures_are_written_and_not_blank(sweep, tmp_path):
    import matplotlib.image as mpimg

    report = build_report([sweep], tmp_path / "report")
    pngs = [p for p in report.files if p.suffix == ".png"]
    assert {p.name for p in pngs} == {"fig5-per-task-success.png", "average-success.png"}
    for png in pngs:
        image = mpimg.imread(png)
        assert image.shape[0] > 200 and image.std() > 0.05  # drawn, not an empty canvas
    text = (tmp_path / "report" / "report.md").read_text()
    assert "Fig. 6 (buffer size) needs runs" in text


def test_buffer_size_and_frechet_weight_figures(tmp_path):
    root = tmp_path / "runs"
    for size in (100, 500, 1000):
        write_run(root / f"m{size}", "ecd", 0, SEED0, kept=[size, size],
                  replay={"memory_size": size})  # fmt: skip
    for weight in (0.1, 10.0):
        write_run(root / f"f{weight}", "ecd", 0, SEED1, kept=[1000, 1000],
                  replay={"frechet_weight": weight})  # fmt: skip
    report = build_report([root], tmp_path / "report")
    names = {p.name for p in report.files}
    assert {"fig6-buffer-size.png", "fig7-frechet-weight.png"} <= names
    for name in ("fig6-buffer-size.png", "fig7-frechet-weight.png"):
        assert (tmp_path / "report" / name).stat().st_size > 10_000
    # Each value's final average success in text too (one seed each: no range).
    text = (tmp_path / "report" / "report.md").read_text()
    # Fig. 7 finds memory 1000 at the default weight (1) among the fig6 runs.
    assert "| method | 100 | 500 | 1000 |" in text and "| method | 0.1 | 1 | 10 |" in text
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert {
        "ecd (frechet_weight=1.0, memory_size=100)",
        "ecd (frechet_weight=10.0, memory_size=1000)",
    } <= {r["variant"] for r in rows.values()}


def test_forward_transfer_against_reference_runs(tmp_path):
    root = tmp_path / "runs"
    write_run(root / "ft", "finetune", 0, SEED0, pad=0)
    # References: window-close AUC 0.5 over its 5 evaluations; faucet-close 0.0.
    write_run(root / "ref-a", "finetune", 0, [(0,), (0,), (1,), (1,), (0.5,)], pad=0,
              sequence="single:window-close-v3")  # fmt: skip
    write_run(root / "ref-b", "finetune", 0, [(0,)] * 5, pad=0, sequence="single:faucet-close-v3")
    build_report([root], tmp_path / "report")
    row = read_csv(tmp_path / "report" / "comparison.csv")["finetune"]
    # AUC in the task's own window: task 0 = mean(0,.5,1,1,1) = 0.7, task 1 = 0.6.
    # FT = mean((0.7 - 0.5) / 0.5, (0.6 - 0) / 1) = mean(0.4, 0.6) = 0.5
    assert float(row["forward_transfer"]) == pytest.approx(0.5)
    assert "forward transfer" in (tmp_path / "report" / "report.md").read_text()


def test_reference_runs_alone_give_a_reference_report(tmp_path):
    for seed, curve in ((0, [(0,), (1,)]), (1, [(1,), (1,)])):
        write_run(tmp_path / "refs" / f"s{seed}", "finetune", seed, curve, pad=0,
                  sequence="single:push-v3")  # fmt: skip
    report = build_report([tmp_path / "refs"], tmp_path / "report")
    with (tmp_path / "report" / "references.csv").open() as f:
        (row,) = list(csv.DictReader(f))
    assert row["task"] == "push-v3" and float(row["auc"]) == pytest.approx(0.75)
    assert report.files[0].name == "report.md"


def test_mixed_sequences_are_refused_naming_them(tmp_path):
    write_run(tmp_path / "a", "finetune", 0, SEED0)
    write_run(
        tmp_path / "b", "finetune", 0, [(0, 0, 0)] * 3, sequence="push-v3,hammer-v3,stick-pull-v3"
    )
    with pytest.raises(ConfigError) as info:
        build_report([tmp_path / "a", tmp_path / "b"], tmp_path / "report")
    message = str(info.value)
    assert "different task sequences" in message and "push-v3,hammer-v3" in message
    assert "window-close-v3,faucet-close-v3" in message and not (tmp_path / "report").exists()


def test_runs_without_metrics_and_empty_folders_are_named(tmp_path):
    run = write_run(tmp_path / "a", "finetune", 0, SEED0)
    (run / "metrics.jsonl").write_text("")
    with pytest.raises(RunDirectoryError, match="no evaluations yet"):
        build_report([run], tmp_path / "report")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RunDirectoryError, match="holds no run directories"):
        build_report([tmp_path / "empty"], tmp_path / "report")
    with pytest.raises(RunDirectoryError, match="does not exist"):
        build_report([tmp_path / "missing"], tmp_path / "report")


def test_cli_report(sweep, tmp_path):
    result = CliRunner().invoke(app, ["report", str(sweep), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    assert "report.md" in result.output and (tmp_path / "r" / "table-i.csv").is_file()
    result = CliRunner().invoke(app, ["report", str(tmp_path / "nope"), "--out", str(tmp_path)])
    assert result.exit_code == 1 and "does not exist" in result.output
    assert "Traceback" not in result.output


# ------------------------------------------------------------------------------ bench rows
def write_rows(path: Path, rows: list[dict]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_distill_fidelity_rows_report(tmp_path):
    rows = []
    for seed, (a, b) in enumerate(((1.0, 0.0), (0.5, 0.5))):
        rows += [
            {"task": "push-v3", "method": "krr", "size": 100, "seed": seed, "success": a,
             "action_mse": 0.2},
            {"task": "hammer-v3", "method": "krr", "size": 100, "seed": seed, "success": b,
             "action_mse": 0.4},
            {"task": "push-v3", "method": "full", "size": 40000, "seed": seed, "success": 1.0,
             "action_mse": 0.1},
        ]  # fmt: skip
    path = write_rows(tmp_path / "rows.jsonl", rows)
    result = CliRunner().invoke(app, ["report", str(path), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    with (tmp_path / "r" / "distill-fidelity.csv").open() as f:
        table = {(r["memory"], r["size"], r["task"]): r for r in csv.DictReader(f)}
    push = table[("krr", "100", "push-v3")]
    assert float(push["success"]) == 0.75 and float(push["success_ci_low"]) == 0.5
    # The mean over tasks is taken per seed first: seed 0 -> 0.5, seed 1 -> 0.5.
    mean = table[("krr", "100", "mean")]
    assert float(mean["success"]) == 0.5 and float(mean["success_ci_high"]) == 0.5
    assert float(mean["action_mse"]) == pytest.approx(0.3)
    assert table[("full", "all", "push-v3")]["success"] == "1"
    assert (tmp_path / "r" / "distill-fidelity.png").stat().st_size > 10_000


def test_continual_bc_rows_report_one_seed_per_file(tmp_path):
    def seed_file(name, final_a):
        return write_rows(tmp_path / name, [
            {"method": "ecd", "finished_task": 0, "task": "a", "success": [1.0, 0.0]},
            {"method": "ecd", "finished_task": 1, "task": "b", "success": [final_a, 1.0]},
        ])  # fmt: skip

    files = [seed_file("s0.jsonl", 0.5), seed_file("s1.jsonl", 1.0)]
    result = CliRunner().invoke(app, ["report", *map(str, files), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    with (tmp_path / "r" / "continual-bc.csv").open() as f:
        (row,) = list(csv.DictReader(f))
    # Seed 0: average (0.5 + 1) / 2 = 0.75, forgetting ((1 - 0.5) + 0) / 2 = 0.25; seed 1: 1, 0.
    assert float(row["average_success"]) == pytest.approx(0.875)
    assert float(row["forgetting"]) == pytest.approx(0.125)
    assert (float(row["forgetting_ci_low"]), float(row["forgetting_ci_high"])) == (0.0, 0.25)


def test_bench_rows_bad_input(tmp_path):
    unknown = write_rows(tmp_path / "u.jsonl", [{"x": 1}])
    result = CliRunner().invoke(app, ["report", str(unknown), "--out", str(tmp_path / "r")])
    assert result.exit_code == 1 and "unknown benchmark" in result.output
    (tmp_path / "bad.jsonl").write_text("{broken\n")
    result = CliRunner().invoke(
        app, ["report", str(tmp_path / "bad.jsonl"), "--out", str(tmp_path)]
    )
    assert result.exit_code == 1 and "line 1 is not JSON" in result.output
    mixed = CliRunner().invoke(app, ["report", str(unknown), str(tmp_path), "--out", str(tmp_path)])
    assert mixed.exit_code == 1 and "not both" in mixed.output


# ------------------------------------------------------------------------------ review fixes
def test_sparse_evaluations_smooth_over_the_last_tenth_of_a_window(tmp_path):
    # 5 evaluations per window (pad=0): K = 1, the last evaluation of the window / of the run.
    write_run(tmp_path / "runs" / "a", "finetune", 0, SEED0, pad=0)
    build_report([tmp_path / "runs"], tmp_path / "report")
    row = read_csv(tmp_path / "report" / "comparison.csv")["finetune"]
    # Final row (0, 1): average 0.5. Forgetting: task 0 1 - 0, task 1 1 - 1: mean 0.5.
    assert float(row["average_success"]) == 0.5 and float(row["forgetting"]) == 0.5
    assert row["average_success_ci_low"] == ""  # one seed: no interval
    assert "K = 1 here" in (tmp_path / "report" / "report.md").read_text()


def test_references_shorter_than_the_window_are_refused(tmp_path):
    write_run(tmp_path / "runs" / "ft", "finetune", 0, SEED0)  # 5,000-step windows
    write_run(tmp_path / "runs" / "ref", "finetune", 0, [(1,)] * 5, pad=0,
              sequence="single:window-close-v3")  # fmt: skip
    with pytest.raises(ConfigError, match="trained 500 steps, fewer than the 5,000"):
        build_report([tmp_path / "runs"], tmp_path / "report")


def test_unfinished_runs_in_a_folder_are_left_out_and_listed(tmp_path):
    root = tmp_path / "sweep"
    write_run(root / "done", "finetune", 0, SEED0)
    half = write_run(root / "half", "finetune", 1, SEED1)
    (half / "summary.json").write_text(json.dumps({"finished": False}))
    started = root / "started"
    started.mkdir()
    (started / "config.json").write_text((half / "config.json").read_text())
    build_report([root], tmp_path / "r1")
    assert read_csv(tmp_path / "r1" / "comparison.csv")["finetune"]["seeds"] == "0"
    text = (tmp_path / "r1" / "report.md").read_text()
    assert "half: unfinished (last evaluation at step 10,000)" in text
    assert "started: no evaluations yet" in text
    build_report([root], tmp_path / "r2", include_unfinished=True)
    assert read_csv(tmp_path / "r2" / "comparison.csv")["finetune"]["seeds"] == "0 1"
    assert "1 unfinished" in (tmp_path / "r2" / "report.md").read_text()
    with pytest.raises(RunDirectoryError, match=r"no run to report.*--include-unfinished"):
        build_report([half], tmp_path / "r3")


def test_identical_runs_count_as_one_seed(tmp_path):
    # A grid over memory_size also repeats `full`, which does not read it: same run twice.
    for size in (100, 1000):
        write_run(tmp_path / "runs" / f"full-{size}", "full", 0, SEED0,
                  replay={"memory_size": size})  # fmt: skip
    build_report([tmp_path / "runs"], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert list(rows) == ["full"] and rows["full"]["seeds"] == "0"


def test_a_run_recorded_before_a_field_existed_is_the_same_variant(tmp_path):
    # Seed 1 was recorded before kl_direction existed; its runs used what is now the default.
    for seed in (0, 1):
        write_run(tmp_path / "runs" / f"ecd-{seed}", "ecd", seed, SEED0)
    path = tmp_path / "runs" / "ecd-1" / "config.json"
    record = json.loads(path.read_text())
    del record["config"]["replay"]["kl_direction"]
    path.write_text(json.dumps(record))
    build_report([tmp_path / "runs"], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert list(rows) == ["ecd"] and rows["ecd"]["seeds"] == "0 1"


def test_a_field_only_other_methods_read_never_splits_a_method(tmp_path):
    # ofss's inner-network reset, recorded before it existed (1) and after (15): the clonex
    # runs are one variant, the ofss runs two, labelled by it.
    for seed in (0, 1):
        for method in ("clonex", "ofss"):
            write_run(tmp_path / "runs" / f"{method}-{seed}", method, seed, SEED0)
    for method in ("clonex", "ofss"):
        path = tmp_path / "runs" / f"{method}-1" / "config.json"
        record = json.loads(path.read_text())
        del record["config"]["replay"]["ofss_reset_every"]
        path.write_text(json.dumps(record))
    build_report([tmp_path / "runs"], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert rows["clonex"]["seeds"] == "0 1"
    assert rows["ofss (ofss_reset_every=15)"]["seeds"] == "0"
    assert rows["ofss (ofss_reset_every=1)"]["seeds"] == "1"


def test_the_kl_weight_labels_only_the_methods_that_weigh_a_kl(tmp_path):
    # ecd at two KL weights beside gpm, which keeps no memory: ecd's rows are labelled by the
    # weight, gpm's row is gpm alone (it does not read the weight it was recorded with).
    for weight in (0.1, 1.0):
        write_run(tmp_path / "runs" / f"ecd-{weight}", "ecd", 0, SEED0,
                  demo={"bc_kl_weight": weight})  # fmt: skip
    write_run(tmp_path / "runs" / "gpm", "gpm", 0, SEED0)
    build_report([tmp_path / "runs"], tmp_path / "report")
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    assert {"ecd (bc_kl_weight=0.1)", "ecd (bc_kl_weight=1.0)", "gpm"} <= set(rows)


def test_the_method_only_kl_fields_name_every_method_that_reads_them():
    """config.py cannot import the methods (torch); the tables it keeps of who reads the KL's
    fields must follow the classes: a new method with a memory, or one that weighs a KL, fails
    here until it is listed."""
    from ecd_robot.config import METHOD_ONLY_FIELDS
    from ecd_robot.continual.registry import METHODS
    from ecd_robot.continual.replay_methods import ClonEx, MemoryMethod

    banks = {n for n, cls in METHODS.items() if issubclass(cls, MemoryMethod)}
    weighted = {n for n in banks if METHODS[n].uses_kl or issubclass(METHODS[n], ClonEx)}
    assert METHOD_ONLY_FIELDS["replay.kl_weight"] == weighted
    assert METHOD_ONLY_FIELDS["demo.bc_kl_weight"] == weighted
    assert METHOD_ONLY_FIELDS["replay.kl_direction"] == banks
    assert METHOD_ONLY_FIELDS["replay.kl_log_std_floor"] == banks


def test_runs_away_from_the_main_setting_keep_their_label(tmp_path):
    # Only Frechet weights 0.1 and 10: no ecd run at the main setting; nothing may crash.
    for weight in (0.1, 10.0):
        write_run(tmp_path / "runs" / f"f{weight}", "ecd", 0, SEED0,
                  replay={"frechet_weight": weight})  # fmt: skip
    write_run(tmp_path / "runs" / "pd", "pd", 0, SEED0, replay={"memory_size": 500})
    report = build_report([tmp_path / "runs"], tmp_path / "report")
    names = {p.name for p in report.files}
    assert "fig7-frechet-weight.png" in names
    # pd was run once, at 500: Table II/III show it under its paper name and its label.
    text = (tmp_path / "report" / "report.md").read_text()
    assert "*Table III: ablation of the components: not enough of its methods were run" in text
    table_csvs = [p for p in report.files if p.name.startswith("table-")]
    assert not table_csvs  # one method each at most: no paper table of two rows
    assert "| pd (memory_size=500) |" in text


def test_one_method_at_several_settings_is_no_paper_table(tmp_path):
    # ecd alone at three KL weights, all at the main setting: three rows, one method.
    for weight in (0.1, 1.0, 10.0):
        write_run(tmp_path / "runs" / f"k{weight}", "ecd", 0, SEED0,
                  demo={"bc_kl_weight": weight})  # fmt: skip
    report = build_report([tmp_path / "runs"], tmp_path / "report")
    text = (tmp_path / "report" / "report.md").read_text()
    assert "*Table I: comparison with replay-based methods: not enough of its methods" in text
    assert not [p for p in report.files if p.name.startswith("table-")]
    assert len(read_csv(tmp_path / "report" / "comparison.csv")) == 3
    # A second method of Table I makes it a comparison, with every ecd row in it.
    write_run(tmp_path / "runs" / "ft", "finetune", 0, SEED0)
    build_report([tmp_path / "runs"], tmp_path / "report")
    assert len(read_csv(tmp_path / "report" / "table-i.csv")) == 4


def test_a_new_render_removes_what_it_no_longer_writes_and_nothing_else(tmp_path):
    for method in ("finetune", "pd", "ecd"):
        write_run(tmp_path / "runs" / method, method, 0, SEED0)
    for weight in (0.1, 10.0):
        write_run(tmp_path / "runs" / f"f{weight}", "ecd", 0, SEED0,
                  replay={"frechet_weight": weight})  # fmt: skip
    out = tmp_path / "report"
    first = {p.name for p in build_report([tmp_path / "runs"], out).files}
    assert {"table-i.csv", "table-ii.csv", "fig7-frechet-weight.png"} <= first
    (out / "notes.txt").write_text("mine")
    for gone in ("finetune", "pd", "f0.1", "f10.0"):
        shutil.rmtree(tmp_path / "runs" / gone)
    second = {p.name for p in build_report([tmp_path / "runs"], out).files}
    assert {p.name for p in out.iterdir()} == second | {"notes.txt"}
    assert not {"table-i.csv", "table-ii.csv", "fig7-frechet-weight.png"} & second


def test_bench_rows_cut_short_or_repeated_are_refused(tmp_path):
    short = write_rows(tmp_path / "short.jsonl", [
        {"method": "ecd", "finished_task": 0, "task": "a", "success": [1.0, 0.0]},
    ])  # fmt: skip
    result = CliRunner().invoke(app, ["report", str(short), "--out", str(tmp_path / "r")])
    assert result.exit_code == 1 and "stopped after 1 of 2 tasks" in result.output
    row = {"task": "push-v3", "method": "krr", "size": 100, "seed": 0, "success": 1.0,
           "action_mse": 0.1}  # fmt: skip
    a = write_rows(tmp_path / "a.jsonl", [row])
    b = write_rows(tmp_path / "b.jsonl", [row, {**row, "init": "subset"}])
    result = CliRunner().invoke(app, ["report", str(a), str(b), "--out", str(tmp_path / "r")])
    assert result.exit_code == 1 and "repeats the measurement" in result.output
    # The same file twice counts once; another init is a memory of its own.
    result = CliRunner().invoke(app, ["report", str(b), str(b), "--out", str(tmp_path / "r")])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "r" / "report.md").read_text()
    assert "| krr | 100 |" in text and "| krr (init subset) | 100 |" in text


def test_fig6_compares_every_method_that_varies_the_memory_size(tmp_path):
    root = tmp_path / "runs"
    for method, seeds in (("ecd", (0, 1)), ("pd", (0,))):
        for size in (100, 1000):
            for seed in seeds:
                rows = SEED0 if seed == 0 else SEED1
                write_run(root / f"{method}{size}s{seed}", method, seed, rows, kept=[size, size],
                          replay={"memory_size": size})  # fmt: skip
    report = build_report([root], tmp_path / "report")
    assert "fig6-buffer-size.png" in {p.name for p in report.files}
    text = (tmp_path / "report" / "report.md").read_text()
    assert "### Fig. 6: per-task buffer size (ecd, pd)" in text  # the larger family first
    rows = read_csv(tmp_path / "report" / "comparison.csv")
    ecd, pd = rows["ecd (memory_size=100)"], rows["pd (memory_size=1000)"]
    (ecd_line,) = [line for line in text.splitlines() if line.startswith("| ecd | ")]
    (pd_line,) = [line for line in text.splitlines() if line.startswith("| pd | ")]
    # ecd: two seeds, so a range; pd: one seed, its value alone.
    assert ecd_line.split(" | ")[1].startswith(f"{float(ecd['average_success']):.2f} [")
    assert pd_line.split(" | ")[2].rstrip(" |") == f"{float(pd['average_success']):.2f}"
