"""Meta-World's dense rewards for the UR5e task scenes (the v2 reward functions Meta-World v3
uses by default), computed on our simulated state, so a policy trained on the UR5e model meets
the reward it met in Meta-World.

Every term is Meta-World's, from the same quantities in Meta-World coordinates: the hand
point (the observation's first three entries), the fingertips' centre (`tcp`, Meta-World's
`tcp_center`, as far below the hand point as Meta-World's), the two finger pads' y (Meta-World's
fingers close along its y axis, as ours do), how far the gripper is open (observation entry 3,
`tcp_opened`), the main object and the goal, and where the object and the fingertips were when
the episode started. Ours differs in one place only: the hammer's orientation term reads the
hammer's rotation away from its resting pose (the angle), where Meta-World reads the distance
of its quaternion from the identity, which is the same function of that angle for the small
rotations it rewards.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from metaworld.utils.reward_utils import hamacher_product, tolerance

SUCCESS_REWARD = 10.0  # every task's reward once its success test holds


@dataclass(frozen=True)
class RewardInputs:
    """One step's state as Meta-World's reward functions read it (Meta-World coordinates)."""

    action: np.ndarray  # the 4-D action of the step
    hand: np.ndarray  # the observation's hand point
    tcp: np.ndarray  # the fingertips' centre
    pad_y: tuple[float, float]  # the finger pads' y: (the larger, the smaller)
    gripper_opened: float  # 0 (shut) .. 1 (open 10 cm or more), Meta-World's observation [3]
    obj: np.ndarray  # the main object (the hammer's handle origin)
    goal: np.ndarray
    obj_init: np.ndarray  # the object where the episode started
    tcp_init: np.ndarray  # the fingertips' centre where the episode started
    obj_rotation: float = 0.0  # rad, the main object turned away from its resting pose
    success: bool = False  # the task's success test at this state
    pad_y_init: tuple[float, float] = (0.0, 0.0)  # the pads' y where the episode started


def gripper_caging(
    x: RewardInputs,
    obj_pos: np.ndarray,
    obj_radius: float,
    pad_success_thresh: float,
    object_reach_radius: float,
    xz_thresh: float,
    high_density: bool = False,
    medium_density: bool = False,
) -> float:
    """Meta-World's `_gripper_caging_reward`: the pads around the object in y, the fingertips
    over it in x-z, the gripper closing once caged, in [0, 1]."""
    pads = np.array(x.pad_y)
    pad_to_obj = np.abs(pads - obj_pos[1])
    caging_margin = np.abs(np.abs(pads - x.obj_init[1]) - pad_success_thresh)
    caging_lr = [
        tolerance(pad_to_obj[i], bounds=(obj_radius, pad_success_thresh),
                  margin=caging_margin[i], sigmoid="long_tail")
        for i in range(2)
    ]  # fmt: skip
    caging_y = hamacher_product(*caging_lr)
    xz = [0, 2]
    xz_margin = float(np.linalg.norm(x.obj_init[xz] - x.tcp_init[xz])) - xz_thresh
    caging_xz = tolerance(
        float(np.linalg.norm(x.tcp[xz] - obj_pos[xz])), bounds=(0, xz_thresh), margin=xz_margin,
        sigmoid="long_tail",
    )  # fmt: skip
    gripper_closed = min(max(0.0, float(x.action[-1])), 1.0)
    caging = hamacher_product(caging_y, float(caging_xz))
    gripping = gripper_closed if caging > 0.97 else 0.0
    value = hamacher_product(caging, gripping)
    if high_density:
        value = (value + caging) / 2
    if medium_density:
        reach_margin = abs(float(np.linalg.norm(x.obj_init - x.tcp_init)) - object_reach_radius)
        reach = tolerance(
            float(np.linalg.norm(obj_pos - x.tcp)), bounds=(0, object_reach_radius),
            margin=reach_margin, sigmoid="long_tail",
        )  # fmt: skip
        value = (value + float(reach)) / 2
    return float(value)


def _in_place(distance: float, radius: float, margin: float) -> float:
    return float(tolerance(distance, bounds=(0, radius), margin=margin, sigmoid="long_tail"))


def push_reward(x: RewardInputs) -> float:
    """push-v3 (SawyerPushEnvV3, v2 reward)."""
    target_radius = 0.05
    tcp_to_obj = float(np.linalg.norm(x.obj - x.tcp))
    target_to_obj = float(np.linalg.norm(x.obj - x.goal))
    in_place = _in_place(target_to_obj, target_radius, float(np.linalg.norm(x.obj_init - x.goal)))
    grasped = gripper_caging(x, x.obj, 0.015, 0.05, 0.01, 0.005, high_density=True)
    reward = 2 * grasped
    if tcp_to_obj < 0.02 and x.gripper_opened > 0:
        reward += 1.0 + reward + 5.0 * in_place
    return SUCCESS_REWARD if target_to_obj < target_radius else float(reward)


def push_wall_reward(x: RewardInputs) -> float:
    """push-wall-v3 (SawyerPushWallEnvV3, v2 reward): past the wall's end, then to the goal."""
    target_radius = 0.05
    midpoint = np.array([-0.05, 0.77, x.obj[2]])
    scaling = np.array([3.0, 1.0, 1.0])
    tcp_to_obj = float(np.linalg.norm(x.obj - x.tcp))
    to_mid = float(np.linalg.norm((x.obj - midpoint) * scaling))
    to_mid_init = float(np.linalg.norm((x.obj_init - midpoint) * scaling))
    to_target = float(np.linalg.norm(x.obj - x.goal))
    part1 = _in_place(to_mid, target_radius, to_mid_init)
    part2 = _in_place(to_target, target_radius, float(np.linalg.norm(x.obj_init - x.goal)))
    grasped = gripper_caging(x, x.obj, 0.015, 0.05, 0.01, 0.005, high_density=True)
    reward = 2 * grasped
    if tcp_to_obj < 0.02 and x.gripper_opened > 0:
        reward = 2.0 * grasped + 1.0 + 4.0 * part1
        if x.obj[1] > 0.75:
            reward = 2 * grasped + 1.0 + 4.0 + 3.0 * part2
    return SUCCESS_REWARD if to_target < target_radius else float(reward)


def shelf_place_reward(x: RewardInputs) -> float:
    """shelf-place-v3 (SawyerShelfPlaceEnvV3, v2 reward): grasp, lift, into the shelf from the
    front (the region under and behind the shelf's front edge earns nothing)."""
    target_radius = 0.05
    obj, target = x.obj, x.goal
    to_target = float(np.linalg.norm(obj - target))
    tcp_to_obj = float(np.linalg.norm(obj - x.tcp))
    in_place = _in_place(to_target, target_radius, float(np.linalg.norm(x.obj_init - target)))
    grasped = gripper_caging(x, obj, 0.02, 0.05, 0.01, 0.01)
    reward = hamacher_product(grasped, in_place)
    beside = target[0] - 0.15 < obj[0] < target[0] + 0.15
    if 0.0 < obj[2] < 0.24 and beside and (target[1] - 3 * target_radius) < obj[1] < target[1]:
        z_scaling = (0.24 - obj[2]) / 0.24
        y_scaling = (obj[1] - (target[1] - 3 * target_radius)) / (3 * target_radius)
        in_place = float(np.clip(in_place - hamacher_product(y_scaling, z_scaling), 0.0, 1.0))
    if 0.0 < obj[2] < 0.24 and beside and obj[1] > target[1]:
        in_place = 0.0
    if tcp_to_obj < 0.025 and x.gripper_opened > 0 and obj[2] - 0.01 > x.obj_init[2]:
        reward += 1.0 + 5.0 * in_place
    return SUCCESS_REWARD if to_target < target_radius else float(reward)


def push_back_caging(x: RewardInputs, obj_radius: float) -> float:
    """SawyerPushBackEnvV3's own `_gripper_caging_reward`: margins from where the pads started,
    a tighter grip band, and caging and gripping averaged (not multiplied)."""
    pad_margin, grip_margin, xz_margin = 0.05, obj_radius + 0.003, 0.01
    to_left, to_right = x.pad_y[0] - x.obj[1], x.obj[1] - x.pad_y[1]
    left_margin = abs(abs(x.obj[1] - x.pad_y_init[0]) - pad_margin)
    right_margin = abs(abs(x.obj[1] - x.pad_y_init[1]) - pad_margin)

    def band(distance: float, high: float, margin: float) -> float:
        return float(tolerance(distance, bounds=(obj_radius, high), margin=margin,
                               sigmoid="long_tail"))  # fmt: skip

    y_caging = hamacher_product(band(to_right, pad_margin, right_margin),
                                band(to_left, pad_margin, left_margin))  # fmt: skip
    y_gripping = hamacher_product(band(to_right, grip_margin, right_margin),
                                  band(to_left, grip_margin, left_margin))  # fmt: skip
    xz = [0, 2]
    xz_caging = tolerance(
        float(np.linalg.norm(x.tcp[xz] - x.obj[xz])), bounds=(0, xz_margin),
        margin=float(np.linalg.norm(x.obj_init[xz] - x.tcp_init[xz])) - xz_margin,
        sigmoid="long_tail",
    )  # fmt: skip
    caging = hamacher_product(y_caging, float(xz_caging))
    gripping = y_gripping if caging > 0.95 else 0.0
    return float((caging + gripping) / 2)


def push_back_reward(x: RewardInputs) -> float:
    """push-back-v3 (SawyerPushBackEnvV3, v2 reward): the puck pulled back toward the arm."""
    target_radius, obj_radius = 0.05, 0.007
    tcp_to_obj = float(np.linalg.norm(x.obj - x.tcp))
    to_target = float(np.linalg.norm(x.obj - x.goal))
    to_target_init = float(np.linalg.norm(x.obj_init - x.goal))
    in_place = _in_place(to_target, target_radius, to_target_init)
    reward = hamacher_product(push_back_caging(x, obj_radius), in_place)
    if tcp_to_obj < 0.01 and 0 < x.gripper_opened < 0.55 and to_target_init - to_target > 0.01:
        reward += 1.0 + 5.0 * in_place
    return SUCCESS_REWARD if to_target < target_radius else float(reward)


HAMMER_HANDLE_LENGTH = 0.14  # m, Meta-World's
HAMMER_HEAD_OFFSET = np.array([0.16, 0.06, 0.0])  # the head from the handle origin (MW axes)


def hammer_reward(x: RewardInputs) -> float:
    """hammer-v3 (SawyerHammerEnvV3, v2 reward): grasp the handle, keep the hammer flat, bring
    the head to the nail; success (the nail driven in) pays only with a reward above 5, as in
    Meta-World, so knocking the nail in some other way does not."""
    handle = x.obj.copy()
    if abs(x.obj[0] - x.hand[0]) < HAMMER_HANDLE_LENGTH / 2:
        handle[0] = x.hand[0]  # the handle is a line, not a sphere: any point along it will do
    # Meta-World: 1 - |q - identity| / 0.4; |q - identity| = sqrt(2 - 2 cos(angle / 2)).
    quat_error = math.sqrt(max(0.0, 2.0 - 2.0 * math.cos(x.obj_rotation / 2)))
    reward_quat = max(1.0 - quat_error / 0.4, 0.0)
    grab = gripper_caging(x, handle, 0.015, 0.02, 0.01, 0.01, high_density=True)
    head = x.obj + HAMMER_HEAD_OFFSET
    lifted = head[2] > 0.02
    in_place = 0.1 * float(lifted) + 0.9 * float(
        tolerance(float(np.linalg.norm(x.goal - head)), bounds=(0, 0.02), margin=0.2,
                  sigmoid="long_tail")
    )  # fmt: skip
    reward = (2.0 * grab + 6.0 * in_place) * reward_quat
    return SUCCESS_REWARD if x.success and reward > 5.0 else float(reward)


REWARDS: dict[str, Callable[[RewardInputs], float]] = {
    "push-v3": push_reward,
    "push-back-v3": push_back_reward,
    "push-wall-v3": push_wall_reward,
    "shelf-place-v3": shelf_place_reward,
    "hammer-v3": hammer_reward,
}
