"""Reading the text files a user names (configs, rules, logs): a file that is missing, cannot be
read or is not UTF-8 text is one line naming it and what it was meant to be, not a traceback."""
from __future__ import annotations

from pathlib import Path

from pimd.errors import ConfigError, PimdError


def read_text(path: str | Path, what: str, error: type[PimdError] = ConfigError) -> str:
    p = Path(path)
    if p.is_dir():
        raise error(f"{p}: is a folder, not a {what}")
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: {what} not found") from None
    except OSError as e:
        raise error(f"{p}: {what} not readable: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise error(f"{p}: {what} is not UTF-8 text (byte {e.start}: {e.object[e.start:e.start + 1]!r})") from None
