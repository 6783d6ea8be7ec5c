"""Sweep specifications: a grid of training runs, written as YAML or given as flags.

A spec is a base config (the fields of `ecd train --config`) and a grid of config fields, each
with a list of values; the sweep is their cartesian product. Grid keys are config leaf names
(`method`, `seed`, `memory_size`) or dotted (`replay.frechet_weight`). Example:

    name: cw10-reduced
    base:
      sequence: cw10
      steps_per_task: 5000
      sac: {start_steps: 1000}
    grid:
      method: [finetune, ecd]
      seed: [0, 1]
    resources: {cpus: 1, gpus: 0}

Each run is named after its grid values (`method=ecd,seed=0`) and written to SWEEP/runs/NAME.
Every expanded config is validated before anything starts, so a typo never costs a sweep.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ecd_robot.config import SECTIONS, TrainConfig, apply_overrides, load_config_file
from ecd_robot.envs.sequences import CW10
from ecd_robot.errors import ConfigError

SPEC_FIELDS = (
    "name",
    "out",
    "base",
    "grid",
    "resources",
    "max_concurrent",
    "records",
    "share_first_task",
)
RESOURCE_FIELDS = ("cpus", "gpus")


@dataclass(frozen=True)
class Resources:
    """What Ray reserves for each run; cpus None: 1 + the run's eval_workers (its processes)."""

    cpus: float | None = None
    gpus: float = 0.0

    def validate(self) -> None:
        if self.cpus is not None and self.cpus <= 0:
            raise ConfigError(f"resources.cpus must be positive, got {self.cpus}")
        if self.gpus < 0:
            raise ConfigError(f"resources.gpus must be zero or positive, got {self.gpus}")


@dataclass
class SweepSpec:
    name: str
    base: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    resources: Resources = field(default_factory=Resources)
    out: str | None = None
    max_concurrent: int | None = None
    # A directory (committed) that receives each finished run's config, metrics and summary; a
    # run recorded there as finished is not run again (on any machine with the checkout).
    records: str | None = None
    # A method whose runs learn the first task for the others: each other method's new run that
    # can (continual/branching.py) starts from a run of this method with the same config outside
    # the methods' own fields (this sweep's, or one already in its directory) once it has
    # learned the first task, instead of learning it again.
    share_first_task: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class PlannedRun:
    """One point of the grid: its directory name, its grid values and its full config."""

    name: str
    values: dict[str, Any]
    config: TrainConfig


def _leaf_sections() -> dict[str, str | None]:
    """Config leaf name -> its section (None for top-level fields); leaf names are unique."""
    defaults = TrainConfig()
    out: dict[str, str | None] = {
        f.name: None for f in dataclasses.fields(TrainConfig) if f.name not in SECTIONS
    }
    for section in SECTIONS:
        out.update({f.name: section for f in dataclasses.fields(getattr(defaults, section))})
    return out


def nested_override(key: str, value: Any) -> dict[str, Any]:
    """`replay.memory_size` or `memory_size` -> {"replay": {"memory_size": value}}."""
    sections = _leaf_sections()
    if "." in key:
        section, leaf = key.split(".", 1)
        if section not in SECTIONS or sections.get(leaf) != section:
            raise ConfigError(f"unknown config field {key!r} in the sweep grid")
        return {section: {leaf: value}}
    if key not in sections:
        close = [name for name in sections if key in name or name in key]
        hint = f" (did you mean {', '.join(sorted(close))}?)" if close else ""
        raise ConfigError(f"unknown config field {key!r} in the sweep grid{hint}")
    section = sections[key]
    return {key: value} if section is None else {section: {key: value}}


def _merge(into: dict[str, Any], extra: dict[str, Any]) -> dict[str, Any]:
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in into.items()}
    for key, value in extra.items():
        if isinstance(value, dict):
            out.setdefault(key, {}).update(value)
        else:
            out[key] = value
    return out


_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]")


def run_name(values: dict[str, Any]) -> str:
    """Directory name of a grid point: `method=ecd,seed=0` (unsafe characters become -)."""
    if not values:
        return "run"
    parts = []
    for key, value in values.items():
        leaf = key.rsplit(".", 1)[-1]
        parts.append(_UNSAFE.sub("-", f"{leaf}={value}"))
    return ",".join(parts)


def _fixed_leaves(base: dict[str, Any]) -> set[str]:
    """Leaf names the base fixes (top-level fields and fields inside its sections)."""
    out = {k for k, v in base.items() if not isinstance(v, dict)}
    for value in base.values():
        if isinstance(value, dict):
            out |= set(value)
    return out


def parse_spec(data: dict[str, Any], default_name: str) -> SweepSpec:
    """Check a spec mapping field by field; unknown fields are named in the error."""
    unknown = sorted(set(data) - set(SPEC_FIELDS))
    if unknown:
        raise ConfigError(
            f"unknown sweep field(s): {', '.join(unknown)}; a sweep file has "
            f"{', '.join(SPEC_FIELDS)}"
        )
    base = data.get("base") or {}
    grid = data.get("grid") or {}
    resources = data.get("resources") or {}
    for label, value in (("base", base), ("grid", grid), ("resources", resources)):
        if not isinstance(value, dict):
            raise ConfigError(f"sweep field {label!r} must be a mapping")
    bad_resources = sorted(set(resources) - set(RESOURCE_FIELDS))
    if bad_resources:
        raise ConfigError(
            f"unknown resources field(s): {', '.join(bad_resources)}; use cpus and gpus"
        )
    for key, values in grid.items():
        if str(key).rsplit(".", 1)[-1] in _fixed_leaves(base):
            raise ConfigError(
                f"{key!r} is both a grid axis and a fixed value in the base (or --set); "
                "keep one of them"
            )
        if not isinstance(values, list) or not values:
            raise ConfigError(f"grid field {key!r} must be a non-empty list of values")
        if len({repr(v) for v in values}) != len(values):
            raise ConfigError(f"grid field {key!r} lists a value twice: {values}")
    max_concurrent = data.get("max_concurrent")
    if max_concurrent is not None and (not isinstance(max_concurrent, int) or max_concurrent < 1):
        raise ConfigError(f"max_concurrent must be a positive integer, got {max_concurrent!r}")
    try:
        cpus = None if resources.get("cpus") is None else float(resources["cpus"])
        gpus = float(resources.get("gpus", 0.0))
    except (TypeError, ValueError):
        raise ConfigError(f"resources cpus and gpus must be numbers, got {resources}") from None
    records = data.get("records")
    if records is not None and (not isinstance(records, str) or not records.strip()):
        raise ConfigError(f"records must be a directory path, got {records!r}")
    share = data.get("share_first_task")
    if share is not None and not isinstance(share, str):
        raise ConfigError(f"share_first_task must be a method's name, got {share!r}")
    spec = SweepSpec(
        name=str(data.get("name") or default_name),
        base=base,
        grid={str(k): list(v) for k, v in grid.items()},
        resources=Resources(cpus=cpus, gpus=gpus),
        out=data.get("out"),
        max_concurrent=max_concurrent,
        records=records,
        share_first_task=share,
    )
    spec.resources.validate()
    return spec


def load_spec(path: Path) -> SweepSpec:
    """Read a sweep YAML file (a preset name works too, see PRESETS)."""
    if str(path) in PRESETS:
        return parse_spec(PRESETS[str(path)], str(path))
    return parse_spec(load_config_file(path), path.stem)


def expand(spec: SweepSpec) -> list[PlannedRun]:
    """The grid's cartesian product in file order; every config validated, names unique."""
    from ecd_robot.continual.registry import check_train_config  # torch: only when expanding

    try:
        base = apply_overrides(TrainConfig(), spec.base)
    except ConfigError as exc:
        raise ConfigError(f"sweep base: {exc}") from None
    keys = list(spec.grid)
    overrides = {key: [nested_override(key, v) for v in spec.grid[key]] for key in keys}
    runs: list[PlannedRun] = []
    seen: dict[str, dict[str, Any]] = {}
    for combo in itertools.product(*(range(len(spec.grid[k])) for k in keys)):
        values = {key: spec.grid[key][i] for key, i in zip(keys, combo, strict=True)}
        data: dict[str, Any] = {}
        for key, i in zip(keys, combo, strict=True):
            data = _merge(data, overrides[key][i])
        name = run_name(values)
        if name in seen:
            raise ConfigError(f"grid points {seen[name]} and {values} get the same name {name!r}")
        seen[name] = values
        config = apply_overrides(base, data)
        try:
            check_train_config(config)  # the run resolves an "auto" backend when it starts
        except ConfigError as exc:
            raise ConfigError(f"sweep run {name}: {exc}") from None
        runs.append(PlannedRun(name, values, config))
    if spec.share_first_task is not None:
        from ecd_robot.continual.registry import method_class

        method_class(spec.share_first_task)  # an unknown name lists the known ones
    return runs


def spec_from_flags(
    name: str,
    base: dict[str, Any],
    grid_flags: list[str],
    set_flags: list[str],
    check: bool = True,
) -> SweepSpec:
    """A spec from `--grid FIELD=V1,V2` and `--set FIELD=V` flags (values parsed as YAML).

    `check=False` leaves the base/grid consistency check to the caller (it merges a file).
    """
    import yaml

    def split(flag: str, option: str) -> tuple[str, str]:
        if "=" not in flag:
            raise ConfigError(f"{option} expects FIELD=VALUE, got {flag!r}")
        key, text = flag.split("=", 1)
        return key.strip(), text

    data = dict(base)
    for flag in set_flags:
        key, text = split(flag, "--set")
        data = _merge(data, nested_override(key, yaml.safe_load(text)))
    grid: dict[str, list[Any]] = {}
    for flag in grid_flags:
        key, text = split(flag, "--grid")
        nested_override(key, None)  # names the field now if it is unknown
        grid[key] = [yaml.safe_load(part) for part in text.split(",")]
    if not check:
        return SweepSpec(name=name, base=data, grid=grid)
    return parse_spec({"name": name, "base": data, "grid": grid}, name)


# Single-task reference runs for CW10's forward transfer: the same SAC, one head per run.
PRESETS: dict[str, dict[str, Any]] = {
    "cw10-references": {
        "name": "cw10-references",
        "base": {"method": "finetune", "steps_per_task": 1_000_000},
        "grid": {"sequence": [f"single:{task}" for task in CW10], "seed": [0, 1, 2]},
    }
}
