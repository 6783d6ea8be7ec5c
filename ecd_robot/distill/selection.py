"""Choosing which transitions of a finished task to keep: the paper's selection baselines."""

from __future__ import annotations

import numpy as np

from ecd_robot.errors import ConfigError


def _check(n: int, k: int) -> None:
    if n == 0:
        raise ConfigError("cannot select a memory from an empty buffer")
    if k > n:
        raise ConfigError(f"memory of {k} requested from a buffer of only {n} transitions")


def random_subset(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
    """k distinct indices uniformly at random (reservoir sampling's result on a full buffer)."""
    _check(n, k)
    return np.sort(rng.choice(n, size=k, replace=False))


def standardise(x: np.ndarray) -> np.ndarray:
    """Z-score columns; constant columns become zeros instead of NaN."""
    std = x.std(axis=0)
    return (x - x.mean(axis=0)) / np.where(std > 1e-8, std, 1.0)


def k_center_greedy(features: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Greedy k-center coreset (Sener & Savarese): repeatedly add the point farthest from the set.

    Cost O(N k d) with an incrementally maintained min-distance array.
    """
    n = len(features)
    _check(n, k)
    x = np.asarray(features, dtype=np.float32)
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = rng.integers(n)
    min_dist = np.square(x - x[chosen[0]]).sum(axis=1)
    for j in range(1, k):
        chosen[j] = int(np.argmax(min_dist))
        np.minimum(min_dist, np.square(x - x[chosen[j]]).sum(axis=1), out=min_dist)
    return chosen


def herding(features: np.ndarray, k: int) -> np.ndarray:
    """iCaRL herding: each pick keeps the chosen set's running mean closest to the data mean."""
    n = len(features)
    _check(n, k)
    x = np.asarray(features, dtype=np.float64)
    target = x.mean(axis=0)
    running = np.zeros_like(target)
    available = np.ones(n, dtype=bool)
    chosen = np.empty(k, dtype=np.int64)
    for j in range(k):
        # distance of the would-be mean (running + x_i) / (j + 1) to the data mean, for all i
        candidate = (running[None, :] + x) / (j + 1)
        dist = np.square(candidate - target).sum(axis=1)
        dist[~available] = np.inf
        i = int(np.argmin(dist))
        chosen[j] = i
        available[i] = False
        running += x[i]
    return chosen


SELECTION_RULES = ("random", "herding", "kcenter")


def select_memory(
    rule: str,
    obs: np.ndarray,
    action: np.ndarray,
    size: int,
    rng: np.random.Generator,
    herding_pool: int = 20_000,
) -> np.ndarray:
    """Indices of `size` transitions chosen by a rule, in standardised [s; a] space.

    Herding chooses from a random pool of `herding_pool` candidates (its cost is
    pool x size x width).
    """
    if rule == "random":
        return random_subset(len(obs), size, rng)
    features = standardise(np.concatenate([obs, action], axis=1))
    if rule == "kcenter":
        return k_center_greedy(features, size, rng)
    if rule == "herding":
        pool = random_subset(len(obs), min(len(obs), max(herding_pool, size)), rng)
        return pool[herding(features[pool], size)]
    raise ConfigError(f"unknown selection rule {rule!r}; valid: {', '.join(SELECTION_RULES)}")
