import mujoco
import numpy as np
import pytest

from ecd_robot.envs import CW10, ContinualWorldEnv
from ecd_robot.envs.expert import collect_expert_data
from ecd_robot.envs.state_setting import HAND_TOLERANCE_M, StateSetter, complete_tuples
from ecd_robot.errors import ConfigError


def visited_states(task: str, count: int = 3) -> np.ndarray:
    """Real states reached by random actions: realisable by construction."""
    env = ContinualWorldEnv(task, seed=5)
    rng = np.random.default_rng(0)
    env.reset()
    states = []
    for k in range(30 * count):
        step = env.step(rng.uniform(-1, 1, 4))
        if k % 30 == 29:
            states.append(step.obs)
    return np.stack(states)


@pytest.mark.parametrize("task", CW10)
def test_realised_states_round_trip_on_every_cw10_task(task):
    setter = StateSetter(task, seed=1, pool_size=120)
    for target in visited_states(task):
        realised = setter.realise(target)
        parts = np.abs(realised.obs - target).reshape(4, 3).max(axis=1)
        assert parts[0] < 0.002  # hand, through the mocap
        assert realised.error < 0.03  # goals and articulated bases come from the reset pool
        step = setter.step(np.zeros(4))
        assert step.obs.shape == (12,) and np.isfinite(step.reward)


@pytest.mark.parametrize("task", CW10)
def test_the_setters_observation_is_the_tasks_own(task):
    # The setter reads positions directly (and kinematics alone in its finite differences),
    # skipping the quaternions of Meta-World's observation: it must read the same numbers.
    setter = StateSetter(task, seed=1, pool_size=2)
    rng = np.random.default_rng(0)
    setter.env.reset()
    for _ in range(40):
        setter.env.step(rng.uniform(-1, 1, 4))
        mujoco.mj_forward(setter.model, setter.data)
        full = setter.raw._get_curr_obs_combined_no_goal()
        own = np.concatenate([full[0:3], full[4:7], full[11:14], setter.raw._target_pos])
        assert np.array_equal(setter._observe(), own)
        assert np.array_equal(setter._observe(kinematics_only=True), own)


def test_the_hand_settles_on_target_whatever_was_realised_before():
    # The hand move ends early once the hand has settled on its target; how it is aimed is
    # measured once per setter, so a state realises the same after any other state.
    targets = visited_states("push-v3", 3)
    alone = StateSetter("push-v3", seed=1, pool_size=60).realise(targets[2])
    setter = StateSetter("push-v3", seed=1, pool_size=60)
    for target in targets:
        realised = setter.realise(target)
        assert np.abs(realised.obs[:3] - target[:3]).max() < 2 * HAND_TOLERANCE_M
        hand_speed = np.linalg.norm(setter.data.body("hand").cvel[3:])
        assert hand_speed < 0.01  # at rest, as the fixed-length move left it
    assert np.array_equal(realised.obs, alone.obs)


def expert_states(task: str, count: int) -> np.ndarray:
    """States the task's expert visits, its articulated objects moved (a knob turned, a handle
    pressed): what distilled states near the task's data ask for."""
    data = collect_expert_data(task, 2, noise=0.1, seed=3)
    return np.asarray(data.obs)[np.linspace(20, len(data.obs) - 1, count).astype(int)]


def test_states_with_articulated_objects_moved_are_realised():
    # faucet-close: the goal sits on the faucet's base, which only the reset places; choosing
    # the reset by the knob's position at its reset angle put it a median 66-88 mm off.
    setter = StateSetter("faucet-close-v3", seed=1, pool_size=150)
    errors = [setter.realise(t).error for t in expert_states("faucet-close-v3", 16)]
    assert np.median(errors) < 0.015
    # handle-press-side: the pressed handle goes past its slide's (soft) limit in the task's
    # own episodes; clipping the joint to its range left it 7 cm up.
    setter = StateSetter("handle-press-side-v3", seed=1, pool_size=150)
    pressed = [t for t in expert_states("handle-press-side-v3", 16) if t[5] < 0.05]
    assert len(pressed) >= 4
    for target in pressed:
        assert abs(setter.realise(target).obs[5] - target[5]) < 0.005


def test_the_hand_reaches_past_a_wall():
    # push-wall: the hand moved with contacts on stopped at the wall, a median 16 mm short.
    setter = StateSetter("push-wall-v3", seed=1, pool_size=100)
    errors = [
        np.linalg.norm(setter.realise(t).obs[:3] - t[:3]) for t in expert_states("push-wall-v3", 16)
    ]
    assert np.median(errors) < 0.005


@pytest.mark.parametrize("task", ["push-v3", "hammer-v3", "shelf-place-v3"])
def test_free_objects_are_set_within_millimetres(task):
    setter = StateSetter(task, seed=1, pool_size=120)
    for target in visited_states(task):
        target = target.copy()
        target[3:5] += np.array([0.02, -0.015])  # move the free object by a couple of cm
        realised = setter.realise(target)
        assert np.abs(realised.obs[3:6] - target[3:6]).max() < 0.002


def test_unrealisable_states_fall_back_and_are_counted():
    states = visited_states("faucet-close-v3", 2)
    far = states.copy()
    far[:, 3:6] += 0.3  # a knob 30 cm away from any faucet base the task can place
    both = np.concatenate([states, far])
    done = complete_tuples("faucet-close-v3", both, np.zeros((4, 4)), tolerance=0.02, pool_size=100)
    assert done.obs.shape == (4, 12) and done.next_obs.shape == (4, 12)
    assert done.error[:2].max() < 0.03 and done.error[2:].min() > 0.1
    assert done.fallbacks == 2
    with pytest.raises(ConfigError, match="12-D"):
        complete_tuples("faucet-close-v3", np.zeros((2, 39)), np.zeros((2, 4)))
    with pytest.raises(ConfigError, match="finite"):
        StateSetter("push-v3", pool_size=5).realise(np.full(12, np.nan))


@pytest.mark.parametrize("task", CW10)
def test_a_restored_episode_start_behaves_as_the_reset_that_made_it(task):
    """restore() must stand in for reset(): same observation, then the same steps and rewards."""
    env = ContinualWorldEnv(task, seed=3, obs_layout="full39")
    env.reset()
    start = env.snapshot()
    actions = np.random.default_rng(1).uniform(-1, 1, (15, 4))
    reference = [env.step(a) for a in actions]
    env.reset()  # another configuration in between: the restore must undo all of it
    env.step(actions[0])
    env.restore(start)
    # (reset()'s own observation can be stale: window-close moves the window without a forward
    # pass. restore() recomputes kinematics, so the first step is where the two must agree.)
    assert env.steps == 0 and not env.episode_success
    for action, ref in zip(actions, reference, strict=True):
        step = env.step(action)
        np.testing.assert_allclose(step.obs, ref.obs, atol=1e-9)
        assert step.reward == pytest.approx(ref.reward, abs=1e-9)
        assert step.success == ref.success


def test_snapshot_is_refused_mid_episode():
    env = ContinualWorldEnv("push-v3", seed=0)
    env.reset()
    env.step(np.zeros(4))
    with pytest.raises(RuntimeError, match="right after reset"):
        env.snapshot()
