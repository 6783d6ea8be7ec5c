"""Move the TCP to one position through the whole stack (safety, IK, ruckig, driver)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ecd_robot.control.control import ControlStack
from ecd_robot.control.safety import SafetyConfig, SafetyEvent, SafetyLayer, tcp_position
from ecd_robot.drivers.base import RobotDriver
from ecd_robot.errors import ConfigError


@dataclass(frozen=True)
class JogResult:
    start: np.ndarray  # TCP position before the move (base frame, m)
    goal: np.ndarray  # the goal as the safety layer allowed it (clipped to the workspace)
    final: np.ndarray  # TCP position at the end
    final_commanded: np.ndarray  # TCP of the last joint command computed (sent unless dry run)
    seconds: float  # driver-clock duration of the move
    dry_run: bool
    events: list[SafetyEvent]
    timing: dict

    @property
    def error(self) -> float:
        return float(np.linalg.norm(self.final - self.goal))


def jog(
    driver: RobotDriver,
    target: np.ndarray,
    *,
    relative: bool = False,
    safety: SafetyConfig | None = None,
    dry_run: bool = False,
    tolerance: float = 1e-3,
    timeout: float = 20.0,
) -> JogResult:
    """Drive the TCP of a connected driver to `target` (or start + target when relative)."""
    target = np.asarray(target, dtype=float)
    if target.shape != (3,) or not np.isfinite(target).all():
        raise ConfigError(f"jog target must be 3 finite numbers (m), got {target!r}")
    if not 0 < timeout < math.inf:
        raise ConfigError(f"jog timeout must be a positive number of seconds, got {timeout}")
    layer = SafetyLayer(safety or SafetyConfig())
    last = {"q": None}

    def remember(state, q: np.ndarray) -> None:
        last["q"] = q

    stack = ControlStack(driver, layer, on_cycle=remember, dry_run=dry_run)
    start = stack.start().tcp_position.copy()
    goal = start + target if relative else np.asarray(target, dtype=float)
    t0 = driver.now()
    if dry_run:  # shadow mode: run the stack for the time the move would take
        distance = float(np.linalg.norm(layer.clip_to_workspace(goal) - start))
        until, next_goal = t0 + distance / stack.cfg.tcp_speed + 1.0, t0
        while driver.now() < until:
            if driver.now() >= next_goal:
                stack.set_goal(goal)
                next_goal += 1.0 / stack.cfg.policy_hz
            state = stack.cycle()
    else:
        state = stack.move_to(goal, tolerance=tolerance, timeout=timeout)
    commanded = tcp_position(last["q"]) if last["q"] is not None else state.tcp_position.copy()
    return JogResult(
        start, layer.clip_to_workspace(goal), state.tcp_position.copy(), commanded,
        driver.now() - t0, dry_run, list(layer.events), stack.timing.summary(),
    )  # fmt: skip
