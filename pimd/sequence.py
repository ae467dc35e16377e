"""A scripted operator: `--sequence stand@0.5,walk@6,damp@20` sends each request at its time."""
from __future__ import annotations

import math
from dataclasses import dataclass

from pimd.errors import PimdError
from pimd.modes import TRANSITIONS


@dataclass
class Sequence:
    steps: list[tuple[float, str]]

    @classmethod
    def parse(cls, text: str) -> "Sequence":
        steps = []
        for item in filter(None, (s.strip() for s in text.split(","))):
            name, sep, at = item.partition("@")
            if not sep or name not in TRANSITIONS:
                raise PimdError(f"--sequence: bad step '{item}' (want REQUEST@SECONDS, requests: {', '.join(TRANSITIONS)})")
            try:
                t = float(at)
            except ValueError:
                t = math.nan
            if not 0.0 <= t < math.inf:  # a step at NaN or infinity would never come
                raise PimdError(f"--sequence: bad time '{at}' in step '{item}' (want seconds from the start, >= 0)")
            steps.append((t, name))
        if not steps:  # it replaces the built-in script: the run would do nothing, saying nothing
            raise PimdError(f"--sequence: {text!r} has no steps (want REQUEST@SECONDS,...)")
        return cls(sorted(steps))

    def __call__(self, loop) -> None:
        now = loop.clock.now() - loop.started_at
        while self.steps and self.steps[0][0] <= now:
            loop.request(self.steps.pop(0)[1])
