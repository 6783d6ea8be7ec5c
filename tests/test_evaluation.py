import numpy as np
import torch

from ecd_robot.continual.evaluation import Evaluator
from ecd_robot.policy import Policy, PolicyMeta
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


def test_policy_acts_in_batches_as_evaluation_needs():
    """Evaluation's lockstep episodes: one noise draw for every row, the deterministic rows'
    masked out, through the same normalise -> actor -> tanh as `act`."""
    net = actor()
    policy = Policy(net, PolicyMeta(TASKS, "cw12", net.spec, (0.1,) * 12, (2.0,) * 12))
    obs = np.random.default_rng(0).normal(size=(4, 12)).astype(np.float32)
    mask = torch.tensor([[1.0], [0.0], [1.0], [0.0]])
    mixed = policy.act_batch(obs, 1, mask, torch.Generator().manual_seed(5))
    sampled = policy.act_batch(obs, 1, True, torch.Generator().manual_seed(5))
    mean = policy.act(obs, "faucet-close-v3")
    np.testing.assert_array_equal(mixed[[1, 3]], mean[[1, 3]])
    np.testing.assert_array_equal(mixed[[0, 2]], sampled[[0, 2]])
    assert not np.array_equal(sampled[[1, 3]], mean[[1, 3]])
    state = torch.get_rng_state()
    policy.act(obs[0], 0)  # deterministic: no noise is drawn from torch's generator
    assert torch.equal(state, torch.get_rng_state())
