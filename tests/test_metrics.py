import pytest

from ecd_robot.continual.metrics import (
    average_performance,
    forgetting,
    forward_transfer,
    reference_auc,
    summarize,
)


def rows_for(successes: list[list[float]], train_tasks: list[int]) -> list[dict]:
    return [
        {"step": 10 * (k + 1), "train_task": t, "success": s}
        for k, (s, t) in enumerate(zip(successes, train_tasks, strict=True))
    ]


# Two tasks, 6 evaluations in each task's window (hand-computed numbers below).
SUCCESS = [
    [0.0, 0.0],
    [0.2, 0.0],
    [0.6, 0.0],
    [0.8, 0.0],
    [1.0, 0.1],
    [1.0, 0.0],  # end of task 0: last five of task 0 for task 0 = (.2+.6+.8+1+1)/5 = 0.72
    [0.9, 0.1],
    [0.5, 0.3],
    [0.3, 0.5],
    [0.1, 0.7],
    [0.1, 0.9],
    [0.0, 1.0],  # last five: task0 (.5+.3+.1+.1+0)/5=0.2, task1 (.3+.5+.7+.9+1)/5=0.68
]
TRAIN = [0] * 6 + [1] * 6


def test_average_performance_last_five():
    perf, per_task = average_performance(rows_for(SUCCESS, TRAIN))
    assert per_task == pytest.approx([0.2, 0.68])
    assert perf == pytest.approx(0.44)


def test_forgetting_end_of_task_minus_end_of_run():
    value, per_task = forgetting(rows_for(SUCCESS, TRAIN), 2)
    # task 0: 0.72 - 0.2 = 0.52; task 1: its window ends the run, so 0.68 - 0.68 = 0.
    assert per_task == pytest.approx([0.52, 0.0])
    assert value == pytest.approx(0.26)


def test_forward_transfer_normalised_auc():
    rows = rows_for(SUCCESS, TRAIN)
    # AUC task 0 = mean(0,.2,.6,.8,1,1) = 0.6; task 1 = mean(.1,.3,.5,.7,.9,1) = 0.5833...
    value, per_task = forward_transfer(rows, [0.5, None])
    assert per_task[0] == pytest.approx((0.6 - 0.5) / 0.5)
    assert per_task[1] is None
    assert value == pytest.approx(0.2)
    _, per_task = forward_transfer(rows, [1.0, 0.25])
    assert per_task[0] is None  # undefined when the reference is perfect
    assert per_task[1] == pytest.approx((3.5 / 6 - 0.25) / 0.75)


def test_reference_auc_uses_the_first_steps_only():
    rows = [
        {"step": s, "train_task": 0, "success": [v]} for s, v in [(10, 0.0), (20, 1.0), (30, 1.0)]
    ]
    assert reference_auc(rows, 20) == pytest.approx(0.5)


def test_summary_includes_buffer_sizes():
    summary = summarize(rows_for(SUCCESS, TRAIN), ["a", "a"], {0: 1000})
    assert summary["buffer_size_per_task"] == [1000, None]  # repeated names stay apart
    assert summary["average_performance"] == pytest.approx(0.44)
    assert "forward_transfer" not in summary


@pytest.mark.parametrize(
    ("steps_per_task", "eval_every", "k"),
    [
        (1_000_000, 20_000, 5),  # Continual World: 50 evaluations per task, the last 5
        (1_000_000, 10_000, 5),  # denser than CW: still 5, as CW's code
        (200_000, 10_000, 2),  # 20 per task: the last tenth
        (5_000, 1_250, 1),  # 4 per task: the last one
        (1_000, 5_000, 1),  # evaluated less than once per task
    ],
)
def test_smoothing_window(steps_per_task, eval_every, k):
    from ecd_robot.continual.metrics import smoothing_window

    assert smoothing_window(steps_per_task, eval_every) == k
