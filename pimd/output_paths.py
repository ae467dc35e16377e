"""Checks of the files and folders a command will write, made before it starts: a path that
cannot be written is one line naming the flag, not a traceback (or a hang, with servers
already running) when the run ends."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pimd.errors import PimdError


def output_file(path: str | Path, flag: str) -> Path:
    """A file `path` that can be written (created or replaced)."""
    p = Path(path)
    if p.is_dir():
        raise PimdError(f"{flag} {p}: is a folder; give a file path")
    folder = p.parent
    if folder.exists() and not folder.is_dir():
        raise PimdError(f"{flag} {p}: {folder} is a file, not a folder")
    if not folder.is_dir():
        raise PimdError(f"{flag} {p}: folder {folder} does not exist")
    _writable(folder, f"{flag} {p}: folder {folder}")
    return p


def output_folder(path: str | Path, flag: str) -> Path:
    """A folder `path` that exists or can be made, and can be written into."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise PimdError(f"{flag} {p}: is a file; give a folder")
    existing = p
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise PimdError(f"{flag} {p}: {existing} is a file, so the folder cannot be made")
    _writable(existing, f"{flag} {p}: {existing}")
    return p


def _writable(folder: Path, what: str) -> None:
    """By writing a scratch file: os.access says yes to root for /proc, /sys and the like, and the
    write then failed at the run's end (or mid-run: the recorder stopped, exit 0)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PimdError(f"{what} is not writable")
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".pimd-write-check-"):
            pass
    except OSError as e:
        raise PimdError(f"{what} is not writable ({e.strerror or e})") from None
