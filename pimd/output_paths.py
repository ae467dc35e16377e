"""Checks of the files and folders a command will write, made before it starts: a path that
cannot be written is one line naming the flag, not a traceback (or a hang, with servers
already running) when the run ends."""
from __future__ import annotations

import os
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
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PimdError(f"{flag} {p}: folder {folder} is not writable")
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
    if not os.access(existing, os.W_OK | os.X_OK):
        raise PimdError(f"{flag} {p}: {existing} is not writable")
    return p
