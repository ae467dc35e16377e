"""The trials' randomisation and the progress display."""
import io
import math

import numpy as np

from pimd.eval_cli import Progress, trials_for
from pimd.eval_trial import (FRICTION, PUSH_EVERY_S, PUSH_FIRST_S, START_XY_M, START_YAW_RAD, Conditions,
                             TrialResult)
from pimd.terrain import make_terrain


def test_conditions_stay_in_their_ranges_and_pushes_follow_the_schedule():
    for seed in range(50):
        c = Conditions.draw(np.random.default_rng(seed), walk_s=20.0, push_n=100.0)
        assert abs(c.start_x) <= START_XY_M and abs(c.start_y) <= START_XY_M and abs(c.start_yaw) <= START_YAW_RAD
        assert FRICTION[0] <= c.friction <= FRICTION[1]
        times = [t for t, _ in c.pushes]
        assert PUSH_FIRST_S[0] <= times[0] <= PUSH_FIRST_S[1] and times[-1] < 20.0
        gaps = np.diff(times)
        assert np.all((gaps >= PUSH_EVERY_S[0]) & (gaps <= PUSH_EVERY_S[1])), gaps
        assert all(0.0 <= d < 2 * math.pi for _, d in c.pushes) and c.push_n == 100.0
        assert Conditions.draw(np.random.default_rng(seed), walk_s=20.0, push_n=0.0).pushes == ()


def test_a_trial_draws_the_same_conditions_whatever_else_runs():
    flat, platform = make_terrain("flat"), make_terrain("platform")
    alone = trials_for([flat], 3, seed=7, walk_s=None, push_n=50.0)
    both = trials_for([platform, flat], 3, seed=7, walk_s=None, push_n=50.0)
    assert [t.conditions for t in alone] == [t.conditions for t in both if t.terrain is flat]
    assert len({t.conditions for t in both}) == 6  # and differ between trials and courses
    assert trials_for([flat], 1, seed=8, walk_s=None, push_n=50.0)[0].conditions != alone[0].conditions
    assert alone[0].walk_s == 20.0 and both[0].walk_s == max(20.0, 2.5 * platform.goal_x)


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_is_a_bar_on_a_terminal_and_lines_otherwise():
    trials = trials_for([make_terrain("flat")], 2, seed=0, walk_s=5.0, push_n=0.0)
    results = [TrialResult("success", None, 4.2, 8.01, 0.5, trials[0].conditions),
               TrialResult("fall", "fall_tilt", 1.5, 0.3, 0.2, trials[1].conditions)]
    term, plain = _Terminal(), io.StringIO()
    for stream in (term, plain):
        p = Progress(2, stream)
        for t, r in zip(trials, results):
            p(t, r, 2)
        p.close()
    assert term.getvalue().count("\r") == 2 and term.getvalue().endswith("success 1  fall 1  trip 0  timeout 0\n")
    assert plain.getvalue().splitlines() == [
        "pimd-eval: flat trial 1/2: success (walked 4.2 s, +8.01 m) [1/2]",
        "pimd-eval: flat trial 2/2: fall (walked 1.5 s, +0.30 m, first trip fall_tilt) [2/2]"]
