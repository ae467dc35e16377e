"""pimd-eval's figures from its trials: success rate with a Wilson interval, falls, trips by kind,
velocity error."""
from __future__ import annotations

import math
from collections import Counter

from pimd.eval_trial import TrialResult

Z95 = 1.959963984540054  # the standard normal's 97.5 % quantile: a two-sided 95 % interval


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """Wilson's score interval for a binomial proportion: unlike the normal approximation it stays
    inside [0, 1] and does not shrink to a point at 0 or n successes."""
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"wilson_interval: {successes} successes in {trials} trials")
    p = successes / trials
    z2n = z * z / trials
    centre = (p + z2n / 2) / (1 + z2n)
    half = z * math.sqrt(p * (1 - p) / trials + z2n / (4 * trials)) / (1 + z2n)
    return max(0.0, centre - half), min(1.0, centre + half)


def trip_kind(monitor: str) -> str:
    """A safety monitor's trip without its source: 'joint_limit:left_knee_joint' -> 'joint_limit'."""
    return monitor.split(":", 1)[0]


def tally(results: list[TrialResult], vx: float) -> dict:
    """One terrain's figures. `trips`: trials by the kind of their first safety trip (a fall the daemon
    saw shows as fall_tilt or base_height there too); `velocity_error`: the mean over the trials that
    walked of |vx - the trial's mean forward base velocity|, None when none walked."""
    n = len(results)
    outcomes = Counter(r.outcome for r in results)
    ok = outcomes["success"]
    low, high = wilson_interval(ok, n)
    errors = [abs(vx - r.mean_vx) for r in results if r.mean_vx is not None]
    return {
        "trials": n,
        "successes": ok,
        "success_rate": round(ok / n, 4),
        "ci95": [round(low, 4), round(high, 4)],
        "falls": outcomes["fall"],
        "trips": dict(sorted(Counter(trip_kind(r.first_trip) for r in results if r.first_trip).items())),
        "tripped": outcomes["trip"],
        "timeouts": outcomes["timeout"],
        "velocity_error": round(sum(errors) / len(errors), 4) if errors else None,
    }
