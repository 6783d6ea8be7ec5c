"""`ecd identify RECORDING.mcap...`: the timing of a real (or simulated) arm and camera, from
recorded episodes, as the randomisations `deploy.randomize` knows, so that the simulation can be
made to match a given arm (`ecd eval --robot ur5e-sim --randomize identified.json`).

- **Servo lag and command latency**, from every servo cycle's command and measured joints: the
  controller's servoJ follows its target through a first-order lag (`servo_lag`, the lookahead
  time), after the command's transport delay (`command_latency`, whole servo periods). Both are
  fitted together by least squares of the measured joint velocities against the velocities of
  the commands delayed and filtered so; on a smooth motion a lag and a delay shift the position
  alike, but they shape its velocity differently, which separates the two.
- **Observation latency**, from the observations: while the gripper carries an object, the
  perceived object follows the measured hand; the lag (whole policy steps) that best aligns
  the object's perceived motion with the hand's, less the observation builder's own smoothing
  lag, is the age of the frames.
- **Camera frame rate and jitter**, from the recorded frames' times.

Each estimate comes with its spread over the recordings (and, for the servo, over the joints):
one value per recording or joint, reported as mean and standard error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.signal import lfilter

from ecd_robot.errors import ConfigError
from ecd_robot.perception.observation import ObservationBuilder
from ecd_robot.recording import topics as T
from ecd_robot.recording.reader import Episode, load_episode

SERVO_PERIOD = 0.002  # s, the e-Series' 500 Hz
MAX_LATENCY_PERIODS = 100  # 0.2 s of command latency at most
MEASURED_AFTER = 2  # cycles from a servo target's velocity to the measured velocity


@dataclass(frozen=True)
class Estimate:
    value: float
    stderr: float
    n: int  # the independent values it is the mean of (recordings or joints)
    unit: str

    def as_dict(self) -> dict[str, float | int | str]:
        return {"value": self.value, "stderr": self.stderr, "n": self.n, "unit": self.unit}


def _estimate(values: list[float], unit: str) -> Estimate:
    values_arr = np.asarray(values, float)
    stderr = (
        float(values_arr.std(ddof=1) / math.sqrt(len(values_arr)))
        if len(values_arr) > 1
        else math.nan
    )
    # Rounded below anything a recording resolves (float noise would print as 5.9e-13 ms).
    return Estimate(round(float(values_arr.mean()), 9), round(stderr, 9), len(values_arr), unit)


def _require(episode: Episode, topics: tuple[str, ...], what: str) -> None:
    missing = [
        t for t in topics if not episode.topics.get(t, None) or not episode.topics[t].messages
    ]
    if missing:
        raise ConfigError(
            f"{episode.path} has no {', '.join(missing)} messages: {what} needs them (record "
            "with ecd deploy --record or ecd eval --robot ur5e-sim --record)"
        )


def _servo_velocity(q0: np.ndarray, cmd: np.ndarray, lag: float, delay: int) -> np.ndarray:
    """The servo target's velocity over each cycle: the commands, `delay` periods late, through
    servoJ's first-order lag, from the first measured joints."""
    alpha = 1.0 - math.exp(-SERVO_PERIOD / lag)
    late = np.concatenate([np.repeat(cmd[:1], delay, axis=0), cmd[: len(cmd) - delay]])
    target = lfilter([alpha], [1.0, alpha - 1.0], late - q0, axis=0) + q0
    return np.diff(target, axis=0) / SERVO_PERIOD


def _servo_residual(qd: np.ndarray, q0: np.ndarray, cmd: np.ndarray, lag: float,
                    delay: int) -> float:  # fmt: skip
    """Mean squared error of the measured joint velocities against the model's. The measured
    velocity two cycles on follows the target's over a cycle: the state is read at a cycle's
    start, and the joint servo takes one period to follow its target's velocity (measured on
    the simulated driver). Velocities, not positions: a delay and a lag shift a smooth motion
    alike, but they change its velocity's shape differently."""
    model = _servo_velocity(q0, cmd, lag, delay)
    n = min(len(model), len(qd) - MEASURED_AFTER)
    err = qd[MEASURED_AFTER : MEASURED_AFTER + n] - model[:n]
    return float((err**2).mean())


def fit_servo(qd: np.ndarray, q0: np.ndarray, cmd: np.ndarray) -> tuple[float, int]:
    """(servo lag in s, command latency in periods) that best explain the measured velocities
    `qd` from the commands: a coarse grid, then a fine one around its best."""

    def best_of(lags, delays, best):
        for delay in delays:
            for lag in lags:
                r = _servo_residual(qd, q0, cmd, float(lag), int(delay))
                if r < best[0]:
                    best = (r, float(lag), int(delay))
        return best

    coarse = best_of(np.arange(0.02, 0.251, 0.01), range(0, MAX_LATENCY_PERIODS + 1, 2),
                     (math.inf, 0.05, 0))  # fmt: skip
    _, lag0, delay0 = coarse
    fine_lags = np.arange(max(0.01, lag0 - 0.01), lag0 + 0.0101, 0.0005)
    fine_delays = range(max(0, delay0 - 3), min(MAX_LATENCY_PERIODS, delay0 + 3) + 1)
    _, lag, delay = best_of(fine_lags, fine_delays, coarse)
    return lag, delay


def servo_timing(episodes: list[Episode]) -> tuple[Estimate, Estimate]:
    """Servo lag and command latency, fitted per recording over all its joints."""
    lags, latencies = [], []
    for episode in episodes:
        _require(episode, (T.JOINT_STATES, T.JOINT_COMMAND), "the servo lag and command latency")
        _, q = episode.joint_positions()
        qd = np.array(
            [[j.velocity for j in m.joints] for m in episode.topics[T.JOINT_STATES].messages]
        )
        _, cmd = episode.joint_commands()
        n = min(len(q), len(cmd))
        if np.abs(np.diff(q[:n], axis=0)).sum() < 0.05:
            continue  # the arm barely moved: nothing to fit
        lag, delay = fit_servo(qd[:n], q[0], cmd[:n])
        lags.append(lag)
        latencies.append(delay * SERVO_PERIOD)
    if not lags:
        raise ConfigError("no recorded arm moved enough to fit the servo (0.05 rad at least)")
    return _estimate(lags, "s"), _estimate(latencies, "s")


def observation_latency(episodes: list[Episode], policy_hz: float) -> Estimate | None:
    """The frames' age in whole policy steps, from carried objects following the hand; None
    if no recording carries anything far enough to tell."""
    values = []
    for episode in episodes:
        _require(episode, (T.OBSERVATION,), "the observation latency")
        _, obs = episode.observations()
        if len(obs) < 10:
            continue
        hand, obj = np.diff(obs[:, 0:3], axis=0), np.diff(obs[:, 3:6], axis=0)
        carried = np.linalg.norm(obj, axis=1) > 1e-3  # steps in which the object moved
        if carried.sum() < 8:
            continue
        scores = []
        for lag in range(0, 11):  # up to 1 s at 10 Hz
            if lag >= len(obj) - 2:
                break
            a, b = obj[lag:], hand[: len(hand) - lag]
            use = carried[lag:]
            scores.append(
                float(
                    (a[use] * b[use]).sum()
                    / (np.linalg.norm(a[use]) * np.linalg.norm(b[use]) + 1e-12)
                )
            )
        # The observation builder's exponential smoothing lags by (1 - w) / w steps itself.
        smoothing = ObservationBuilder.smoothing
        values.append((int(np.argmax(scores)) - (1 - smoothing) / smoothing) / policy_hz)
    return _estimate(values, "s") if values else None


def camera_timing(episodes: list[Episode]) -> tuple[Estimate, Estimate]:
    """Frame rate (Hz) and jitter (ms, the spread of the frame intervals)."""
    rates, jitters = [], []
    for episode in episodes:
        _require(episode, (T.IMAGE,), "the camera's frame rate")
        times = episode.topics[T.IMAGE].times
        if len(times) < 3:
            continue
        dt = np.diff(times)
        rates.append(1.0 / float(dt.mean()))
        jitters.append(1000.0 * float(dt.std()))
    if not rates:
        raise ConfigError("no recording has three or more camera frames")
    return _estimate(rates, "Hz"), _estimate(jitters, "ms")


def identify(paths: list[Path], policy_hz: float = 10.0) -> dict:
    """Every estimate the recordings allow, and the randomisation that reproduces them."""
    if not paths:
        raise ConfigError("give one or more recordings (.mcap)")
    episodes = [load_episode(p) for p in paths]
    lag, latency = servo_timing(episodes)
    fps, jitter = camera_timing(episodes)
    obs_latency = observation_latency(episodes, policy_hz)
    estimates = {"servo_lag": lag, "command_latency": latency, "camera_fps": fps,
                 "camera_jitter_ms": jitter}  # fmt: skip
    randomize = {
        "servo_lag": round(min(max(lag.value, 0.03), 0.2), 4),
        "command_latency": round(latency.value, 4),
    }
    if obs_latency is not None:
        estimates["observation_latency"] = obs_latency
        randomize["observation_latency"] = round(obs_latency.value, 3)
    return {
        "recordings": [str(p) for p in paths],
        "estimates": {k: v.as_dict() for k, v in estimates.items()},
        "randomize": randomize,
    }
