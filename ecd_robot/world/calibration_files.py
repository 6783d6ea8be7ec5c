"""Where camera calibrations live. A person's calibrations (`ecd calibrate` writes them) go in
the calibration directory: `$ECD_CALIBRATION_DIR`, or `calibration/` under the working
directory. The package ships a calibration of each simulated camera rig (package data,
`world/calibration/`), so a simulated deployment runs wherever ecd is installed; a file in the
calibration directory takes its place. A real camera has no shipped calibration."""

from __future__ import annotations

import os
from pathlib import Path

SHIPPED_DIR = Path(__file__).resolve().parent / "calibration"


def calibration_dir() -> Path:
    """The directory `ecd calibrate` writes to and deployments look in first."""
    return Path(os.environ.get("ECD_CALIBRATION_DIR") or "calibration")


def calibration_output(name: str) -> Path:
    """Where `ecd calibrate` saves the calibration called `name` by default."""
    return calibration_dir() / f"{name}.yaml"


def calibration_file(name: str) -> Path:
    """The calibration called `name` that a deployment reads: the calibration directory's, else
    the shipped one; where neither exists, the calibration directory's path (the error names
    it, with the command that makes it)."""
    own, shipped = calibration_output(name), SHIPPED_DIR / f"{name}.yaml"
    return own if own.exists() or not shipped.exists() else shipped
