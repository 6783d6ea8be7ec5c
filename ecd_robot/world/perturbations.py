"""The named perturbations of a simulated cell, as data: each one's unit, what it does and the
magnitudes that mean something, and the `NAME=MAG,...` text (or `ecd identify`'s JSON file)
that selects them. Applying them is `deploy.randomize`'s; this part is here, without MuJoCo or
OpenCV, so that a run's config can be checked before anything is built.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ecd_robot.errors import ConfigError, UnknownNameError


@dataclass(frozen=True)
class Perturbation:
    name: str
    unit: str
    what: str
    high: float  # the largest magnitude that means something (refused above)
    low: float = 0.0
    needs_camera: bool = False  # acts on the camera, its images or its detections


PERTURBATIONS: dict[str, Perturbation] = {
    p.name: p
    for p in (
        Perturbation("camera_position", "mm", "the calibration's camera position is this far "
                     "from the true one, in a random direction", 500.0, needs_camera=True),
        Perturbation("camera_rotation", "deg", "the calibration's camera orientation is off by "
                     "this angle about a random axis", 45.0, needs_camera=True),
        Perturbation("camera_focal", "fraction", "the calibration's focal lengths are off by this "
                     "fraction (random sign)", 0.5, needs_camera=True),
        Perturbation("lighting", "fraction", "the scene's lights are this fraction brighter or "
                     "dimmer (random sign)", 0.95, needs_camera=True),
        Perturbation("contrast", "fraction", "the image's contrast is reduced by this fraction "
                     "(faded prints, glare)", 0.95, needs_camera=True),
        Perturbation("marker_size", "fraction", "the printed markers are this fraction larger or "
                     "smaller than the size the detector assumes (random sign)", 0.5,
                     needs_camera=True),
        Perturbation("pixel_noise", "grey levels", "Gaussian sensor noise of this standard "
                     "deviation on every pixel", 100.0, needs_camera=True),
        Perturbation("dropout", "probability", "each marker's detection is lost in a frame with "
                     "this probability", 1.0, needs_camera=True),
        Perturbation("observation_latency", "s", "the policy acts on the observation from this "
                     "long ago (in whole policy steps: 0.1 s at 10 Hz)", 2.0),
        Perturbation("command_latency", "s", "every servo command reaches the arm this late "
                     "(in whole 2 ms servo periods)", 0.5),
        Perturbation("servo_lag", "s", "servoJ's lookahead time (nominal 0.05 s; the controller "
                     "takes 0.03-0.2 s)", 0.2, 0.03),
        Perturbation("object_mass", "fraction", "the objects are this fraction heavier or lighter "
                     "(random sign)", 0.9),
        Perturbation("friction", "fraction", "every surface's sliding friction is this fraction "
                     "higher or lower (random sign)", 0.9),
        Perturbation("table_height", "mm", "the table and everything on it (objects, goal, "
                     "fixtures) are this far higher or lower than the task frame assumes "
                     "(random sign); the arm's base stays", 100.0),
    )
}  # fmt: skip


def describe() -> str:
    """One line per perturbation: name, unit, what it does."""
    return "\n".join(f"{p.name} ({p.unit}): {p.what}" for p in PERTURBATIONS.values())


def check_magnitude(name: str, magnitude: float) -> float:
    if name not in PERTURBATIONS:
        raise UnknownNameError("randomisation", name, list(PERTURBATIONS))
    p = PERTURBATIONS[name]
    if not math.isfinite(magnitude) or not p.low <= magnitude <= p.high:
        raise ConfigError(
            f"randomisation {name} takes a magnitude in [{p.low:g}, {p.high:g}] {p.unit}, "
            f"got {magnitude}"
        )
    return float(magnitude)


def parse_randomization(text: str | None) -> dict[str, float]:
    """`NAME=MAG,NAME=MAG` -> {name: magnitude}, every part checked; empty -> {}. A path to a
    JSON file (`ecd identify`'s output) reads its "randomize" mapping."""
    if text and text.strip().endswith(".json"):
        return _from_file(Path(text.strip()))
    out: dict[str, float] = {}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        name, sep, value = (s.strip() for s in part.partition("="))
        if not sep:
            raise ConfigError(f"randomisation {part.strip()!r} needs a magnitude: NAME=MAG")
        try:
            magnitude = float(value)
        except ValueError:
            raise ConfigError(f"randomisation {name}: {value!r} is not a number") from None
        if name in out:
            raise ConfigError(f"randomisation {name} is given twice")
        out[name] = check_magnitude(name, magnitude)
    return out


def _from_file(path: Path) -> dict[str, float]:
    try:
        spec = json.loads(path.read_text())["randomize"]
        return {str(k): check_magnitude(str(k), float(v)) for k, v in spec.items()}
    except FileNotFoundError:
        raise ConfigError(f"no randomisation file {path}") from None
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(
            f'{path} is not a randomisation file (JSON with a "randomize" mapping of '
            f"names to magnitudes, as ecd identify writes): {exc}"
        ) from None


def spec_text(spec: dict[str, float]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in spec.items())


def refuse_camera_perturbations(spec: dict[str, float], where: str) -> None:
    """Camera perturbations mean nothing to ground-truth observations: refused, not ignored."""
    camera = [n for n in spec if PERTURBATIONS[n].needs_camera]
    if camera:
        raise ConfigError(
            f"randomisations {', '.join(camera)} act on the camera; {where} observes the ground "
            "truth (use camera perception)"
        )
