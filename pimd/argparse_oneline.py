"""argparse that reports a bad flag on one line and exits 2, like every other bad input."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """Also: no abbreviated flags. On a robot `--v 1` must not quietly mean `--vx 1` (or `--vy`
    once another `--v...` flag exists): a flag is spelled out or refused."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str):  # noqa: D401 - argparse API
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)
