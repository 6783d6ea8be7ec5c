"""Limits of every numeric command-line option, checked before a command does anything (issue 16).

One table, keyed by the option's name (a command may override a name's limit), so a number
that makes no sense is refused in one line that says why, before a driver connects, a server
binds or a file is written: a NaN target for `robot jog`, a port past 65535, a 100,000 dpi
marker sheet, a policy rate with no servo cycle in a step. `tests/test_bad_input.py` walks the
CLI and fails if a numeric option has no entry here (`train`'s options are config fields,
checked, finiteness included, by the config's own loading and `TrainConfig.validate`, which
name the config field, as a config file's errors do).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

from ecd_robot.errors import ConfigError

GIB = 1024**3


def available_memory() -> int:
    """Bytes this machine can still give (MemAvailable), or its physical memory if unknown."""
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


@dataclass(frozen=True)
class Limit:
    low: float | None = None  # inclusive unless low_open
    high: float | None = None  # inclusive
    why: str = ""
    low_open: bool = False

    def check(self, flag: str, value: float) -> None:
        below = self.low is not None and (value <= self.low if self.low_open else value < self.low)
        above = self.high is not None and value > self.high
        if below or above:
            low = (
                "" if self.low is None else f"{'>' if self.low_open else '>='} {_number(self.low)}"
            )
            high = "" if self.high is None else f"<= {_number(self.high)}"
            span = " and ".join(part for part in (low, high) if part)
            reason = f" ({self.why})" if self.why else ""
            raise ConfigError(f"{flag} must be {span}, got {_number(value)}{reason}")


def _number(value: float) -> str:
    return f"{int(value):,}" if float(value).is_integer() else f"{value:g}"


SEED = Limit(0, 2**32 - 1, "seeds are unsigned 32-bit, as numpy and Meta-World take them")
# An evaluation process holds its own MuJoCo, Meta-World and torch: 550-580 MB resident each
# (`ecd eval policies/cw10-ecd --tasks push-v3,hammer-v3 --workers 2`, sampled with ps).
WORKER_BYTES = 0.6 * GIB


def worker_limit() -> Limit:
    most = max(1, int(available_memory() // WORKER_BYTES))
    return Limit(0, most, f"each is a process of ~0.6 GiB; {most} fit in the free memory")


LIMITS: dict[str, Limit] = {
    "seed": SEED,
    "episodes": Limit(1, 100_000, "at least one; 100,000 already run for days"),
    "deterministic_episodes": Limit(0, 100_000),
    "max_steps": Limit(1, 10_000, "at least one step; Meta-World's episodes are 500"),
    "camera": Limit(0, 63, "a camera index"),
    "views": Limit(6, 500, "a calibration needs 6 views; more than 500 add nothing"),
    "port": Limit(0, 65535, "a TCP port; 0 lets the system pick"),
    # A printer resolves at most ~2400 dpi; there a 6 cm marker is a 5,700 px square (~100 MB).
    "dpi": Limit(100, 2400, "printers resolve 100 to 2400 dpi"),
    "samples": Limit(1, 1_000_000),
    "ik_targets": Limit(1, 100_000),
    "timeout": Limit(0, 600, "seconds", low_open=True),
    "x": Limit(-2, 2, "m from the base; the UR5e reaches 0.85 m"),
    "y": Limit(-2, 2, "m from the base; the UR5e reaches 0.85 m"),
    "z": Limit(-2, 2, "m from the base; the UR5e reaches 0.85 m"),
    # The servo loop runs at 500 Hz: a policy step must hold at least one servo cycle.
    "policy_hz": Limit(0, 500, "Hz; the servo loop runs at 500 Hz", low_open=True),
    "press_limit": Limit(0, 150, "N; the controller stops the arm at 150 N", low_open=True),
    "noise": Limit(0, 2, "std of the action noise; actions lie in [-1, 1]"),
    "size": Limit(1, 1_000_000, "distilled pairs"),
    "frechet_weight": Limit(0, 1e6),
    "iterations": Limit(1, 1_000_000),
    "ofss_reset_every": Limit(1, 1_000_000, "iterations; 1: a fresh inner network every one"),
    "task_index": Limit(0, 99),
    "cpus_per_run": Limit(0, 1024, low_open=True),
    "gpus_per_run": Limit(0, 64),
    "max_concurrent": Limit(1, 10_000),
    "num_cpus": Limit(1, 4096),
}
# collect keeps every transition in lists until the end: 225 kB an episode at its peak
# (measured with tracemalloc, push-v3, 5 against 25 episodes).
COLLECT_EPISODE_BYTES = 225_000


def collect_limit() -> Limit:
    most = min(100_000, max(1, int(available_memory() // (2 * COLLECT_EPISODE_BYTES))))
    return Limit(1, most, f"~225 kB each in memory until written; {most:,} fit in half the free")


# Per command, where a name means something else there or depends on the machine.
COMMAND_LIMITS = {("collect", "episodes"): collect_limit}
NO_LIMITS = {"train"}  # its options are config fields: the config checks them

# Options that contradict each other: (command, option, option, why). Both count as given when
# neither is None nor False (flags and optional paths).
CONFLICTS: list[tuple[str, str, str, str]] = [
    ("deploy", "sim", "hardware", "choose one: the simulated UR5e or the real one"),
    ("calibrate", "sim", "hardware", "choose one: the simulated camera or the real one"),
    ("deploy", "ground_truth_calibration", "calibration", "the sim's true camera or a file"),
    ("eval", "ground_truth_calibration", "calibration", "the sim's true camera or a file"),
    ("robustness", "ground_truth_calibration", "calibration", "the sim's true camera or a file"),
    ("deploy", "no_record", "record_dir", "record nothing, or record there"),
    ("deploy", "hardware", "ground_truth_calibration", "the real camera has no ground truth"),
    ("deploy", "hardware", "compare", "a real arm has no Meta-World twin to compare with"),
    ("deploy", "sim", "live", "--live sends commands to the real arm"),
    ("deploy", "sim", "robot_ip", "--robot-ip names the real arm"),
    ("calibrate", "sim", "robot_ip", "--robot-ip names the real arm"),
    ("robot_jog", "live", "dry_run", "--live sends commands, --dry-run never does"),
]


def limit_for(command: str, name: str) -> Limit | None:
    if name == "workers":  # depends on the machine: computed when asked
        return worker_limit()
    if (command, name) in COMMAND_LIMITS:
        return COMMAND_LIMITS[(command, name)]()
    return LIMITS.get(name)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def check_options(command: str, values: dict[str, Any]) -> None:
    """Refuse, naming the flags, two options that contradict each other, and any numeric option
    that is not finite or out of its limits."""
    for where, first, second, why in CONFLICTS:
        given = [values.get(name) not in (None, False) for name in (first, second)]
        if where == command and all(given):
            raise ConfigError(f"{_flag(first)} and {_flag(second)} contradict each other ({why})")
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if command in NO_LIMITS:
            continue
        flag = _flag(name)
        if not math.isfinite(value):
            raise ConfigError(f"{flag} must be a finite number, got {value}")
        limit = limit_for(command, name)
        if limit is not None:
            limit.check(flag, value)
