"""Checks of a command line before any work: every path that will be written, every asset read.

A run can take minutes (an arm experiment, eight); a ``--report`` path that cannot be written
must be refused before it starts, not found out after it ends. Each check raises
:class:`BadInput` with one line naming the option or key and what is wrong; the CLI prints it
and exits with status 2, having written nothing. Nothing here creates a file or a folder:
a path is judged by what exists (the file itself, else its nearest existing folder), and a
folder's writability by the permission bits and by opening an anonymous temporary file in it
(gone when closed: the permission bits do not tell a read-only file system, or root).
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from pathlib import Path


class BadInput(ValueError):
    """A command line that cannot be run; the message is one line."""


def _nearest_existing(path: Path) -> Path:
    for candidate in [path, *path.parents]:
        if candidate.exists():
            return candidate
    return Path(".")


def _writable(folder: Path) -> bool:
    if not os.access(folder, os.W_OK | os.X_OK):
        return False
    try:
        with tempfile.TemporaryFile(dir=folder):
            return True
    except OSError:
        return False


def check_output_file(path: Path | None, option: str) -> None:
    """``path`` can be written as a file (the report or the trace), or BadInput."""
    if path is None:
        return
    if path.is_dir():
        raise BadInput(f"{option} {path}: is a directory; give a file name")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.exists():
        raise BadInput(f"{option} {path}: folder {parent} does not exist")
    if not parent.is_dir():
        raise BadInput(f"{option} {path}: {parent} is not a folder")
    if not _writable(parent):
        raise BadInput(f"{option} {path}: folder {parent} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise BadInput(f"{option} {path}: file is not writable")


def check_data_dir(path: Path, option: str = "--data-dir") -> None:
    """``path`` is, or can be created as, a writable folder, or BadInput."""
    if path.exists() and not path.is_dir():
        raise BadInput(f"{option} {path}: is a file, not a folder")
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise BadInput(f"{option} {path}: {existing} is a file, not a folder")
    if not _writable(existing):
        what = "folder" if existing == path else f"folder {existing} (to create it in)"
        raise BadInput(f"{option} {path}: {what} is not writable")


def check_asset(path: Path, key: str, source: Path) -> None:
    """An asset the scenario names (the URDF) exists as a file, or BadInput."""
    if not path.is_file():
        raise BadInput(f"{source}: {key}: file not found: {path}")


def positive_finite(text: str) -> float:
    """argparse type: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive number of seconds, got {text!r}"
        ) from None
    if not math.isfinite(value) or value <= 0.0:
        raise argparse.ArgumentTypeError(
            f"expected a positive, finite number of seconds, got {text!r}"
        )
    return value


def non_negative_int(text: str) -> int:
    """argparse type: a whole number >= 0 (a seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text!r}")
    return value
