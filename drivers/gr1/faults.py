"""Faults gathered between two ``poll_faults`` calls, one per (source, kind)."""
from __future__ import annotations

from pimd.drivers.base import Fault


class FaultLog:
    """Aggregates repeats: a fault's value is how many times it happened since the last drain,
    or the value given with it (a streak length, an error code), and its message the last one.
    Used from the control thread only."""

    def __init__(self) -> None:
        self._pending: dict[tuple[str, str], list] = {}  # -> [count, value or None, message]
        self.totals: dict[str, int] = {}  # kind -> count since start, for stats()

    def note(self, source: str, kind: str, message: str, value: float | None = None) -> None:
        entry = self._pending.setdefault((source, kind), [0, None, ""])
        entry[0] += 1
        entry[1] = value
        entry[2] = message
        self.totals[kind] = self.totals.get(kind, 0) + 1

    def drain(self) -> list[Fault]:
        pending, self._pending = self._pending, {}
        return [Fault(source, kind, float(count if value is None else value), message)
                for (source, kind), (count, value, message) in pending.items()]
