"""The stand-up ramp starts from the pose measured in its first tick, however it was reached."""
import numpy as np

from fault_harness import Harness
from pimd.modes import Mode


def test_a_stand_right_after_a_reset_ramps_from_the_measured_pose(robot, standing, stand_policy):
    """The ramp's start was the pose of the last passive tick. A reset and a stand in the same poll
    (a script, two queued bus commands, a sequence) leave damp for stand-up with no passive tick in
    between, so the ramp started from a stale pose (here the default one, 0.48 rad off the sagging
    robot's): the gains rose toward a pose the robot was not in, the jerk the ramp exists to avoid."""
    h = Harness(robot, standing, stand_policy, Mode.HOLD, seed=7)
    h.at(2, lambda h: h.loop.safety.estop("test", h.loop.ticks))

    def reset_and_stand(h: Harness) -> None:
        assert h.loop.request("reset") and h.loop.request("stand")

    h.at(12, reset_and_stand)  # ten damped ticks: the robot sags away from its standing pose
    h.run(13)
    assert h.loop.modes.mode == Mode.STANDUP
    cmd, q = h.driver.written, h.loop.state.q
    assert np.abs(cmd.q - q).max() < 0.01, np.abs(cmd.q - q).max()
    assert np.abs(h.loop.modes.default - q).max() > 0.2  # the default pose is far: the ramp has work to do
