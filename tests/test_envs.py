import numpy as np
import pytest

from ecd_robot.envs import (
    CW10,
    CW20,
    ContinualWorldEnv,
    project_observation,
    resolve_sequence,
)
from ecd_robot.errors import ConfigError, UnknownNameError


def test_cw10_order_and_cw20():
    assert CW10 == (
        "hammer-v3",
        "push-wall-v3",
        "faucet-close-v3",
        "push-back-v3",
        "stick-pull-v3",
        "handle-press-side-v3",
        "push-v3",
        "shelf-place-v3",
        "window-close-v3",
        "peg-unplug-side-v3",
    )
    assert resolve_sequence("cw20") == CW20 and len(CW20) == 20 and CW20[10:] == CW10
    assert resolve_sequence("CW10") == CW10


def test_user_sequences_and_unknown_names():
    assert resolve_sequence("push-v3, hammer-v3") == ("push-v3", "hammer-v3")
    assert resolve_sequence("single:push-v3") == ("push-v3",)
    with pytest.raises(UnknownNameError) as info:
        resolve_sequence("push-v3,hamer-v3")
    assert "hamer-v3" in str(info.value) and "hammer-v3" in str(info.value)
    with pytest.raises(ConfigError):
        resolve_sequence("push-v3,,hammer-v3")


def test_observation_layout_picks_hand_objects_goal():
    obs39 = np.arange(39, dtype=np.float64)
    obs12 = project_observation(obs39, "cw12")
    assert obs12.dtype == np.float32
    np.testing.assert_array_equal(obs12, [0, 1, 2, 4, 5, 6, 11, 12, 13, 36, 37, 38])
    assert project_observation(obs39, "full39").shape == (39,)


def test_env_observation_matches_raw_state():
    env = ContinualWorldEnv("push-v3", seed=0)
    obs = env.reset()
    assert obs.shape == (12,)
    raw = env.raw
    np.testing.assert_allclose(obs[0:3], raw.get_endeff_pos(), atol=1e-5)  # the hand
    np.testing.assert_allclose(obs[9:12], raw._target_pos, atol=1e-5)  # goal is observable
    np.testing.assert_array_equal(obs[6:9], 0.0)  # push has no second object
    assert ContinualWorldEnv("push-v3", seed=0, obs_layout="full39").reset().shape == (39,)


def test_reset_randomisation_is_seeded():
    a = ContinualWorldEnv("push-v3", seed=11)
    b = ContinualWorldEnv("push-v3", seed=11)
    first = [a.reset() for _ in range(3)]
    second = [b.reset() for _ in range(3)]
    for x, y in zip(first, second, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(first[0], first[1])  # a fresh configuration at every reset
    c = ContinualWorldEnv("push-v3", seed=12)
    assert not np.allclose(c.reset(), first[0])


def test_rng_state_round_trip_reproduces_resets():
    env = ContinualWorldEnv("window-close-v3", seed=5)
    env.reset()
    state = env.rng_state()
    expected = env.reset()
    other = ContinualWorldEnv("window-close-v3", seed=99)
    other.set_rng_state(state)
    np.testing.assert_array_equal(other.reset(), expected)


def test_episode_truncates_at_limit_and_rejects_bad_actions():
    env = ContinualWorldEnv("window-close-v3", seed=0, episode_steps=5)
    env.reset()
    steps = [env.step(np.zeros(4)) for _ in range(5)]
    assert [s.truncated for s in steps] == [False] * 4 + [True]
    assert not any(s.terminated for s in steps)  # Meta-World never terminates: bootstrap
    with pytest.raises(RuntimeError):
        env.step(np.zeros(4))
    env.reset()
    with pytest.raises(ConfigError):
        env.step(np.zeros(3))
    with pytest.raises(ConfigError):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))


def test_success_counts_at_any_step():
    # Meta-World's scripted expert closes the window; success must stick once reached.
    from metaworld.policies import SawyerWindowCloseV3Policy

    env = ContinualWorldEnv("window-close-v3", seed=0, obs_layout="full39")
    policy = SawyerWindowCloseV3Policy()
    obs = env.reset()
    flags = []
    for _ in range(200):
        step = env.step(policy.get_action(obs.astype(np.float64)))
        flags.append(step.success)
        obs = step.obs
    assert any(flags) and env.episode_success
