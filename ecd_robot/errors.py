"""Errors the user can act on. The CLI prints their message without a traceback and exits 1."""

import zipfile
import zlib


class EcdError(Exception):
    """Base class: the message says what was wrong and what to do about it."""


class ConfigError(EcdError):
    """A configuration value is invalid, unknown, or contradicts a saved run."""


class UnknownNameError(ConfigError):
    """A task, sequence or method name is not known; the message lists the valid ones."""

    def __init__(self, kind: str, name: str, valid: list[str]) -> None:
        shown = ", ".join(valid)
        super().__init__(f"unknown {kind} {name!r}; valid {kind}s: {shown}")
        self.kind = kind
        self.name = name
        self.valid = valid


class CheckpointError(EcdError):
    """A checkpoint or run directory is missing, incomplete or corrupt."""


class RunDirectoryError(EcdError):
    """A run directory cannot be created or used as asked (exists, missing, mismatched)."""


class NonFiniteLossError(EcdError):
    """A loss became NaN or inf during training; the run was checkpointed before stopping."""


class TrainingInterrupted(EcdError):
    """Training stopped on request (Ctrl-C, SIGTERM) after writing a checkpoint."""


def one_line(exc: BaseException, limit: int = 200) -> str:
    """A library's error message as one line: whitespace collapsed, the middle of an overlong
    one cut (torch's weights-only refusal runs over several lines of advice)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    marker = "WeightsUnpickler error:"
    if marker in text:  # the part that says what is wrong; the rest is torch's boilerplate
        text = "weights-only unpickler: " + text.split(marker, 1)[1].split(" Check the ")[0].strip()
    return text if len(text) <= limit else text[: limit - 1] + "…"


# What numpy and zipfile raise for a damaged .npz (cut short, not a zip, a bad member, a
# corrupt compressed stream): every reader of saved arrays catches these and names the file.
NPZ_DAMAGE = (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)
