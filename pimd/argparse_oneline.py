"""argparse that reports a bad flag on one line and exits 2, like every other bad input."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    """Also: no abbreviated flags. On a robot `--v 1` must not quietly mean `--vx 1` (or `--vy`
    once another `--v...` flag exists): a flag is spelled out or refused. And no empty values:
    `--record "$DIR"` with DIR unset must not quietly mean "no recording" (or `-o ""` the
    current folder)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        ns, rest = super().parse_known_args(args, namespace)
        for action in self._actions:
            value = getattr(ns, action.dest, None)
            empty = [v for v in (value if isinstance(value, list) else [value]) if isinstance(v, str) and not v.strip()]
            if empty and action.default != "":
                self.error(f"argument {'/'.join(action.option_strings) or action.dest}: empty value {empty[0]!r}")
        return ns, rest

    def error(self, message: str):  # noqa: D401 - argparse API
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)
