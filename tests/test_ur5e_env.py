"""The UR5e task scenes as environments (issue 20): the whole deployment stack per step,
Meta-World's rewards (checked against Meta-World's own on its own states), episodes, stops, the
Gymnasium wrapper and training on `ur5e:` tasks."""

from __future__ import annotations

import json
import math
import re
import warnings

import numpy as np
import pytest

from ecd_robot.deploy.policies import scripted_policy
from ecd_robot.deploy.ur5e_env import UR5eTaskEnv
from ecd_robot.envs.expert import scripted_policy as metaworld_expert
from ecd_robot.envs.metaworld_env import ContinualWorldEnv
from ecd_robot.envs.sequences import resolve_sequence
from ecd_robot.envs.task_envs import make_task_env
from ecd_robot.envs.task_names import metaworld_twin
from ecd_robot.errors import ConfigError, UnknownNameError
from ecd_robot.sim.rewards import REWARDS, RewardInputs, gripper_caging

# Table IV's four, and push-back-v3 (CW10's, with the same puck).
SCENES = ("push-v3", "push-wall-v3", "shelf-place-v3", "hammer-v3", "push-back-v3")


def _expert_episode(env: UR5eTaskEnv, task: str, steps: int = 200) -> tuple[list, list]:
    policy = scripted_policy(task)
    obs, rewards, steps_taken = env.reset(), [], []
    for _ in range(steps):
        step = env.step(policy(obs))
        rewards.append(step.reward)
        steps_taken.append(step)
        obs = step.obs
        if step.terminated or step.truncated:
            break
    return rewards, steps_taken


@pytest.mark.parametrize("task", SCENES)
def test_the_scripted_expert_succeeds_through_the_stack_and_the_reward_pays_for_it(task):
    env = make_task_env(f"ur5e:{task}", seed=3)
    assert isinstance(env, UR5eTaskEnv)
    rewards, steps = _expert_episode(env, task)
    assert env.episode_success
    first = next(i for i, s in enumerate(steps) if s.success)
    # The shaped reward climbs as the task progresses and is high once it succeeds (10 only
    # within 5 cm of the goal: tighter than push-wall's, shelf-place's and push-back's success
    # radius, which the equality test below covers on Meta-World's own states).
    assert max(rewards[first:]) > 5.0 and max(rewards[:first]) < 10.0
    assert max(rewards[:first]) > 1.0 and np.mean(rewards[:5]) < np.mean(rewards[first - 5 : first])
    assert all(s.obs.shape == (12,) and s.obs.dtype == np.float32 for s in steps)


def _mw_inputs(raw, obs39: np.ndarray, action: np.ndarray) -> RewardInputs:
    """Meta-World's own state, as our reward functions read it."""
    left, right = raw.get_body_com("leftpad"), raw.get_body_com("rightpad")
    return RewardInputs(
        action=action, hand=obs39[:3], tcp=raw.tcp_center.copy(), pad_y=(left[1], right[1]),
        gripper_opened=float(obs39[3]), obj=obs39[4:7], goal=raw._target_pos,
        obj_init=raw.obj_init_pos, tcp_init=raw.init_tcp,
        pad_y_init=(float(getattr(raw, "init_left_pad", left)[1]),
                    float(getattr(raw, "init_right_pad", right)[1])),
        obj_rotation=2 * math.acos(min(1.0, float(obs39[7]))),  # the hammer's quaternion w
        success=bool(raw.data.joint("NailSlideJoint").qpos[0] > 0.09)
        if "hammer" in raw.__class__.__name__.lower() else False,
    )  # fmt: skip


@pytest.mark.parametrize("task", SCENES)
def test_the_rewards_equal_meta_worlds_own_on_meta_worlds_states(task):
    """Our reward functions, fed Meta-World's state, give Meta-World's reward at every step of
    an expert episode (the hammer's quaternion term from its angle: the same number)."""
    # Seed 0 of push-back-v3 is one Meta-World's own expert fails: take one it succeeds on.
    env = ContinualWorldEnv(task, seed=1 if task == "push-back-v3" else 0, obs_layout="full39")
    expert = metaworld_expert(task)
    obs = env.reset()
    ours, theirs = [], []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Constant.*may be too high")
        for _ in range(200):
            action = np.clip(expert.get_action(obs), -1.0, 1.0)
            step = env.step(action)
            obs = step.obs
            theirs.append(step.reward)
            exact = env.raw._get_obs()  # float64, as Meta-World's reward read it (obs: float32)
            ours.append(REWARDS[task](_mw_inputs(env.raw, exact, action)))
    ours, theirs = np.array(ours), np.array(theirs)
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-9)
    assert theirs.max() == 10.0  # the episode reached success: every branch was exercised


def test_caging_is_zero_far_away_and_one_around_a_held_object():
    start = {"obj_init": np.array([0.0, 0.6, 0.02]), "tcp_init": np.array([0.0, 0.6, 0.2])}
    base = dict(hand=np.zeros(3), gripper_opened=1.0, goal=np.ones(3), **start)
    far = RewardInputs(action=np.zeros(4), tcp=np.array([0.0, 0.6, 0.2]), pad_y=(0.65, 0.55),
                       obj=np.array([0.3, 0.8, 0.02]), **base)  # fmt: skip
    held = RewardInputs(action=np.array([0, 0, 0, 1.0]), tcp=np.array([0.0, 0.6, 0.02]),
                        pad_y=(0.62, 0.58), obj=np.array([0.0, 0.6, 0.02]), **base)  # fmt: skip
    assert gripper_caging(far, far.obj, 0.015, 0.05, 0.01, 0.005) < 0.01
    assert gripper_caging(held, held.obj, 0.015, 0.05, 0.01, 0.005) > 0.99


def test_resets_are_seeded_and_the_generator_state_round_trips():
    env = UR5eTaskEnv("ur5e:push-v3", seed=11)
    first = env.reset()
    again = UR5eTaskEnv("ur5e:push-v3", seed=11).reset()
    assert np.array_equal(first, again)
    state = env.rng_state()
    second = env.reset()
    assert not np.array_equal(first[3:], second[3:])  # a fresh placement each reset
    env.set_rng_state(state)
    assert np.array_equal(env.reset(), second)
    # Every reset starts the hand at Meta-World's start point, the same every time.
    np.testing.assert_allclose(first[:3], second[:3], atol=3e-3)
    np.testing.assert_allclose(first[:3], [0.0, 0.6, 0.2], atol=3e-3)


def test_a_protective_stop_ends_the_episode_as_a_failure_with_its_cause():
    """Meta-World's hammer expert keeps pressing after the nail is in: on the UR5e the
    controller protective-stops it, which ends the episode (terminated) with the reason."""
    env = UR5eTaskEnv("ur5e:hammer-v3", seed=0)
    _, steps = _expert_episode(env, "hammer-v3")
    last = steps[-1]
    assert last.terminated and not last.truncated and len(steps) < 200
    assert env.last_info["ended_by"] == "safety"
    assert "protective stop" in env.last_info["cause"]
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(4))


def test_the_time_limit_truncates_and_bad_actions_are_refused():
    env = UR5eTaskEnv("ur5e:push-v3", seed=0, episode_steps=3)
    env.reset()
    with pytest.raises(ConfigError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(ConfigError, match="4 entries"):
        env.step(np.zeros(3))
    steps = [env.step(np.zeros(4)) for _ in range(3)]
    assert [s.truncated for s in steps] == [False, False, True]
    assert not any(s.terminated for s in steps)


def test_camera_perception_sees_what_the_truth_says():
    truth = UR5eTaskEnv("ur5e:push-v3", seed=5)
    camera = UR5eTaskEnv("ur5e:push-v3", seed=5, perception="camera")
    a, b = truth.reset(), camera.reset()
    np.testing.assert_allclose(a[:3], b[:3], atol=1e-6)  # the hand is measured, not seen
    np.testing.assert_allclose(a[3:6], b[3:6], atol=0.01)  # the puck through ArUco
    np.testing.assert_allclose(a[9:11], b[9:11], atol=0.01)  # the goal marker
    # The goal marker lies on its surface; its height is the scene's nominal offset.
    assert abs(a[11] - b[11]) < 0.02
    step = camera.step(np.zeros(4))
    assert step.obs.shape == (12,) and not step.terminated
    camera.close()


def test_unknown_ur5e_tasks_and_layouts_are_refused_with_the_choices():
    with pytest.raises(UnknownNameError, match="ur5e:push-v3"):
        resolve_sequence("ur5e:push-v3,ur5e:reach-v3")
    assert resolve_sequence("push-v3,ur5e:push-v3") == ("push-v3", "ur5e:push-v3")
    assert metaworld_twin("ur5e:hammer-v3") == "hammer-v3"
    with pytest.raises(ConfigError, match="cw12"):
        UR5eTaskEnv("ur5e:push-v3", seed=0, obs_layout="full39x")
    with pytest.raises(ConfigError, match="perception"):
        UR5eTaskEnv("ur5e:push-v3", seed=0, perception="lidar")


def test_the_gymnasium_environment_passes_gymnasiums_checker():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("ecd_robot.deploy.ur5e_gym:ecd/ur5e-push-wall-v3")
    assert env.spec.max_episode_steps == 200
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=4)
    obs2, _ = env.reset(seed=4)
    assert np.array_equal(obs, obs2) and env.observation_space.contains(obs)
    _, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and not terminated and not truncated
    assert set(info) >= {"success", "episode_success"}
    env.close()


def test_ecd_train_learns_a_ur5e_sequence_with_a_memory(tmp_path):
    """`ecd train --sequence ur5e:...` runs the trainer on the UR5e model: demonstrations from
    the twin's expert rolled out on the UR5e, memories per task, files named without colons."""
    from typer.testing import CliRunner

    from ecd_robot.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(app, [
        "train", "--sequence", "ur5e:push-v3,ur5e:shelf-place-v3", "--learner", "bc",
        "--demos", "2", "--memory-size", "50", "--steps-per-task", "20", "--eval-every", "20",
        "--eval-episodes", "1", "--eval-workers", "0", "--method", "pd", "--out", str(out),
        "--demo-cache", str(tmp_path / "demos"), "--ur5e-randomize", "object_mass=0.3",
    ])  # fmt: skip
    assert result.exit_code == 0, result.output
    # The perturbation reached every environment the run built: evaluation's among them.
    from ecd_robot.continual.evaluation import _ENV_CACHE

    built = [envs for (name, _, options), envs in _ENV_CACHE.items() if name.startswith("ur5e:")]
    assert built and all(env.randomize == {"object_mass": 0.3} for envs in built for env in envs)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["tasks"] == ["ur5e:push-v3", "ur5e:shelf-place-v3"]
    assert sorted(p.name for p in (out / "memories").iterdir()) == [
        "task-00-ur5e-push-v3.npz", "task-01-ur5e-shelf-place-v3.npz",
    ]  # fmt: skip
    # Entries only: each has a hidden lock file beside it (see DemoSource.load).
    demos = sorted(p.name for p in (tmp_path / "demos").glob("*.npz"))
    assert demos and all(":" not in name for name in demos)
    # Demonstrations under a perturbation are cached apart from nominal ones.
    assert all(re.search(r"-s\d+-[0-9a-f]{10}\.npz$", name) for name in demos), demos
