"""Files written whole or not at all, by any number of writers (`outputs.replace_atomically`).

A sweep runs several trainings of one seed at once, and each collects the same demonstrations
into the shared cache: with one fixed temporary name, one writer's move took the other's file
away mid-write, and the second move then failed, killing its training."""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from ecd_robot.envs.expert import ExpertDataset
from ecd_robot.outputs import replace_atomically


def _dataset(rows: int) -> ExpertDataset:
    rng = np.random.default_rng(rows)
    return ExpertDataset(
        obs=rng.normal(size=(rows, 12)).astype(np.float32),
        action=rng.normal(size=(rows, 4)).astype(np.float32),
        reward=np.zeros(rows, np.float32),
        next_obs=rng.normal(size=(rows, 12)).astype(np.float32),
        done=np.zeros(rows, np.float32),
        episode=np.zeros(rows, np.int64),
        episode_success=np.ones(1, np.float32),
        meta={"task": "push-v3"},
    )


def test_writers_racing_for_one_cache_file_all_succeed_and_leave_one_whole_file(tmp_path):
    path = tmp_path / "cache" / "push-v3-e50-n0.1-s0.npz"
    data = _dataset(20_000)  # a few MB: long enough a write for the writers to overlap
    errors: list[BaseException] = []

    def write_many() -> None:
        try:
            for _ in range(6):
                data.save(path)
        except BaseException as exc:  # the test reports every writer's failure
            errors.append(exc)

    writers = [threading.Thread(target=write_many) for _ in range(4)]
    for w in writers:
        w.start()
    for w in writers:
        w.join()
    assert errors == []
    assert np.array_equal(ExpertDataset.load(path).obs, data.obs)
    assert os.listdir(path.parent) == [path.name]  # no temporary file left behind


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "memory.npz"
    path.write_bytes(b"the old contents")

    def fails_midway(tmp: Path) -> None:
        tmp.write_bytes(b"half of it")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_atomically(path, fails_midway)
    assert path.read_bytes() == b"the old contents"
    assert os.listdir(tmp_path) == ["memory.npz"]


def test_the_file_gets_the_permissions_of_a_plain_write_and_keeps_its_suffix(tmp_path):
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(1))
    seen: list[str] = []

    def write(tmp: Path) -> None:
        seen.append(tmp.name)
        np.savez(tmp, x=np.ones(1))  # savez would append .npz to a name without it

    replace_atomically(tmp_path / "new.npz", write)
    assert seen[0].endswith(".npz") and seen[0].startswith(".new.npz.")
    assert (tmp_path / "new.npz").stat().st_mode == plain.stat().st_mode
    assert np.load(tmp_path / "new.npz")["x"][0] == 1.0
