"""argparse that reports a bad flag on one line and exits 2, like every other bad input."""
from __future__ import annotations

import argparse
import sys


class OneLineParser(argparse.ArgumentParser):
    def error(self, message: str):  # noqa: D401 - argparse API
        print(f"{self.prog}: {message}", file=sys.stderr)
        raise SystemExit(2)
