import torch

from ecd_robot.continual.evaluation import Evaluator
from ecd_robot.rl.networks import MultiHeadActor, NetworkSpec

TASKS = ("window-close-v3", "faucet-close-v3")


def actor() -> MultiHeadActor:
    torch.manual_seed(0)
    return MultiHeadActor(NetworkSpec(12, 4, len(TASKS), hidden_size=32))


def evaluate(workers: int, seed: int, indices=None):
    evaluator = Evaluator(TASKS, "cw12", n_stochastic=2, n_deterministic=1, workers=workers)
    try:
        return evaluator.evaluate(actor(), seed, indices)
    finally:
        evaluator.close()


def test_worker_processes_match_in_process_evaluation():
    in_process = evaluate(0, seed=4)
    parallel = evaluate(2, seed=4)
    assert in_process == parallel
    assert [r.task_name for r in parallel] == list(TASKS)
    assert all(0.0 <= r.success <= 1.0 for r in parallel)


def test_evaluation_is_seeded_and_subsettable():
    first = evaluate(0, seed=4, indices=[1])
    assert first == evaluate(0, seed=4, indices=[1])
    assert [r.task_index for r in first] == [1]
    assert first[0].episode_return != evaluate(0, seed=5, indices=[1])[0].episode_return
