"""Every course's goal line: GOAL_BEYOND past the last edge the robot has to get over, on level
ground (FLAT_GOAL ahead on flat)."""
import numpy as np
import pytest

from pimd.perception.scripted_motion import hall
from pimd.terrain import FLAT_GOAL, GOAL_BEYOND, START, TERRAIN_NAMES, make_terrain

# the last edge of each course at its default parameters: where the ground under the centre line last changes
LAST_EDGE = {
    "stairs_up": START + 7 * 0.30,  # the riser up onto the landing
    "stairs_down": START + 7 * 0.30,  # the last step down to the floor
    "platform": START + 2.0,  # stepping off the platform's far end
    "gap": START + 0.3,  # the far side of the gap
    "slope": START + 0.5 / np.tan(np.radians(15.0)),  # the top of the slope
}


@pytest.mark.parametrize("name", TERRAIN_NAMES)
def test_the_goal_lies_past_the_last_edge_on_level_ground(name):
    t = make_terrain(name)
    if name == "flat":
        assert t.goal_x == FLAT_GOAL
        return
    xs = np.linspace(0.0, t.goal_x, 20001)
    h = t.height(xs, 0.0)
    changes = xs[1:][np.abs(np.diff(h)) > 1e-9]
    assert changes.size and changes.max() == pytest.approx(t.goal_x - GOAL_BEYOND, abs=1e-3), (name, changes.max())
    if name in LAST_EDGE:
        assert t.goal_x == pytest.approx(LAST_EDGE[name] + GOAL_BEYOND, abs=1e-9)
    beyond = t.height(np.linspace(t.goal_x - GOAL_BEYOND + 1e-3, t.goal_x + 0.3, 50), 0.0)
    assert np.ptp(beyond) == 0.0  # the base stands over level ground when it crosses the line


def test_the_goal_follows_the_course_parameters_and_the_hall():
    assert make_terrain("stairs_up", steps=4).goal_x == pytest.approx(START + 3 * 0.30 + GOAL_BEYOND)
    assert make_terrain("platform", length=1.0).goal_x == pytest.approx(START + 1.0 + GOAL_BEYOND)
    mixed = make_terrain("mixed")
    assert hall(mixed).goal_x == mixed.goal_x < 16.2  # the perceptive run's hall keeps it, inside the course
