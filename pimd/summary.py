"""The end-of-run summary, the same keys for every kind of run."""
from __future__ import annotations

from pimd.loop import ControlLoop


def summarize(loop: ControlLoop, terrain: str | None, *, fell: bool = False, base_height_min: float | None = None,
              distance_x: float | None = None, **extra) -> dict:
    """`fell`, `base_height_min`, `distance_x`: ground truth where an emulator knows it; a fall
    seen by the daemon's own monitors always counts."""
    fell = fell or any(t.monitor == "fall_tilt" for t in loop.safety.trips)
    return {
        "robot": loop.robot.robot,
        "variant": loop.robot.variant,
        "terrain": terrain,
        "policy": str(loop.policy.path),
        "policy_kind": loop.contract.kind,
        "backend": loop.policy.backend,
        "ticks": loop.ticks,
        "overruns": loop.clock.overruns,
        "fell": bool(fell),
        "final_mode": loop.modes.mode.value,
        "base_height_min": base_height_min,
        "distance_x": distance_x,
        "modes": [{"t": round(t - loop.started_at, 3), "mode": m, "why": w} for t, m, w in loop.modes.history],
        "trips": [str(t) for t in loop.safety.trips],
        "driver": loop.driver.stats(),
        "heights": None if loop.heights is None else loop.heights.stats(),  # None: a blind policy
        "stopped_by_signal": loop.stop_requested,
        **extra,
    }
