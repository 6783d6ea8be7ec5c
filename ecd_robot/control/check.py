"""Self-checks of the UR5e stack, shared by `ecd robot check` and `bench/control_loop.py`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ecd_robot.control.control import ControlConfig, ControlStack
from ecd_robot.control.ik import TcpIk
from ecd_robot.control.safety import SafetyLayer, tcp_position
from ecd_robot.drivers.mujoco_driver import MujocoUR5eDriver
from ecd_robot.robot import ur5e_description as desc
from ecd_robot.robot.kinematics import (
    HOME_Q,
    JOINT_LOWER,
    JOINT_UPPER,
    CrossCheck,
    MujocoKinematics,
    cross_check,
    load_mujoco_model,
)
from ecd_robot.world.workspace import WORKSPACE_HIGH, WORKSPACE_LOW


def model_summary() -> dict:
    """What the model is: joints, limits, masses, servo gains, TCP and home pose."""
    model = load_mujoco_model()
    _, tcp = MujocoKinematics(model).forward(HOME_Q)
    return {
        "model": str(desc.MJCF_PATH),
        "bodies": model.nbody,
        "joints": list(desc.JOINT_NAMES),
        "joint_lower_rad": list(desc.JOINT_LOWER),
        "joint_upper_rad": list(desc.JOINT_UPPER),
        "link_mass_kg": list(desc.LINK_MASS),
        "arm_mass_kg": round(sum(desc.LINK_MASS), 3),
        "servo_kp": list(desc.SERVO_KP),
        "physics_step_s": float(model.opt.timestep),
        "tcp_offset_m": desc.TCP_OFFSET,
        "home_q": list(desc.HOME_Q),
        "home_tcp_m": [round(float(x), 4) for x in tcp[:3, 3]],
        "workspace_low_m": list(WORKSPACE_LOW),
        "workspace_high_m": list(WORKSPACE_HIGH),
    }


def ik_round_trip(targets: int = 100, seed: int = 0) -> dict:
    """IK from home to random workspace targets, checked on an independent FK."""
    ik, fk = TcpIk(), MujocoKinematics()
    errors, inside = [], True
    for p in np.random.default_rng(seed).uniform(WORKSPACE_LOW, WORKSPACE_HIGH, (targets, 3)):
        ik.reset(HOME_Q)
        result = ik.solve(p, tolerance=1e-4, max_steps=1500)
        errors.append(float(np.linalg.norm(fk.forward(result.q_cmd)[1][:3, 3] - p)))
        inside &= bool(((result.q_cmd >= JOINT_LOWER) & (result.q_cmd <= JOINT_UPPER)).all())
    mm = 1000 * np.array(errors)
    return {
        "targets": targets,
        "max_error_mm": float(mm.max()),
        "median_error_mm": float(np.median(mm)),
        "within_joint_limits": inside,
    }


def tracking_run(speed: float = 0.1, distance: float = 0.2, rest_s: float = 1.0) -> dict:
    """The full stack on the simulated arm: rest, a straight move at `speed`, rest again.

    Tracking error is |TCP of the command sent - measured TCP|, i.e. what the servo lags by;
    the timing covers the 500 Hz path (trajectory sample + safety) and each IK step."""
    driver = MujocoUR5eDriver()
    driver.connect()
    errors: list[tuple[float, float]] = []
    cfg = replace(ControlConfig(), tcp_speed=speed)
    stack = ControlStack(
        driver,
        SafetyLayer(),
        cfg,
        on_cycle=lambda state, command: errors.append(
            (driver.now(), float(np.linalg.norm(tcp_position(command) - state.tcp_position)))
        ),
    )
    start = stack.start().tcp_position.copy()
    end = start + np.array([distance, 0.0, 0.0])

    def hold(goal: np.ndarray, seconds: float) -> None:
        """Issue `goal` at the policy rate for `seconds`, cycling the stack meanwhile."""
        until, next_goal = driver.now() + seconds, driver.now()
        while driver.now() < until:
            if driver.now() >= next_goal:
                stack.set_goal(goal)
                next_goal += 1.0 / cfg.policy_hz
            stack.cycle()

    hold(start, rest_s)
    rest = [e for _, e in errors]
    move_start = driver.now()
    hold(end, distance / speed + 0.5)
    moving = [e for t, e in errors if move_start + 0.2 <= t <= move_start + distance / speed - 0.2]
    settle_from = len(errors)
    hold(end, rest_s)
    settled = [e for _, e in errors[settle_from:]]
    final = float(np.linalg.norm(driver.read_state().tcp_position - end))
    return {
        "speed_m_s": speed,
        "tcp_error_at_rest_mm": 1000 * float(np.max(rest + settled)),
        "tcp_error_moving_max_mm": 1000 * float(np.max(moving)),
        "tcp_error_moving_median_mm": 1000 * float(np.median(moving)),
        "final_position_error_mm": 1000 * final,
        "timing": stack.timing.summary(),
        "safety_events": len(stack.safety.events),
    }


# Pass criteria of `ecd robot check`: the three FK implementations agree within these, and IK
# reaches every workspace target within IK_MAX_ERROR_MM without leaving the joint limits.
FK_MAX_POSITION_MM, FK_MAX_ROTATION_DEG = 0.1, 0.01
IK_MAX_ERROR_MM = 1.0


@dataclass(frozen=True)
class RobotCheck:
    """`ecd robot check`'s findings: the model, the FK cross-check, the IK round trip and a
    tracking run of the simulated loop."""

    model: dict
    fk: CrossCheck
    ik: dict
    loop: dict

    @property
    def failure(self) -> str | None:
        """What failed, or None."""
        if not self.fk.within(FK_MAX_POSITION_MM, FK_MAX_ROTATION_DEG):
            return "FK cross-check"
        if not (self.ik["max_error_mm"] < IK_MAX_ERROR_MM and self.ik["within_joint_limits"]):
            return "IK round trip"
        return None

    def report(self) -> dict:
        return {"model": self.model, "fk": asdict(self.fk), "ik": self.ik, "loop": self.loop}


def robot_check(samples: int = 1000, ik_targets: int = 100) -> RobotCheck:
    """The whole check: FK on `samples` random configurations, IK to `ik_targets` targets."""
    return RobotCheck(model_summary(), cross_check(samples), ik_round_trip(ik_targets),
                      tracking_run())  # fmt: skip
