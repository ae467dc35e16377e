"""A perceptive policy waits in hold for its first usable heights (the map still building is not
a fault, a walk request is refused meanwhile); once they came, stale heights trip as always."""
import asyncio
import logging
import math

from pimd.emulated_run import build_emulated_loop
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.heights import HeightSample
from pimd.modes import Mode
from pimd.robot_config import load_robot_config
from pimd.safety import Reaction
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


class Gate:
    """The inner source's samples while open; a source with no map (age inf, nothing valid) while closed."""

    def __init__(self, inner):
        self.inner, self.open = inner, False

    def sample(self) -> HeightSample:
        h = self.inner.sample()
        return h if self.open else HeightSample(z=h.z * math.nan, base_z=h.base_z, age_s=math.inf, valid_fraction=0.0)

    def stats(self) -> dict:
        return {"open": self.open}


def test_walk_waits_for_the_first_usable_heights(tmp_path, caplog):
    robot = load_robot_config("h1")
    policy = load_policy(quiet_pim_artifacts(robot, tmp_path / "h1_pim")[0])
    loop, _ = build_emulated_loop(robot, make_terrain("flat"), policy, heights="ground-truth")
    gate = loop.heights = Gate(loop.heights)
    assert not loop.heights_ready
    loop.modes.enter(Mode.HOLD, 0.0, "test")
    with caplog.at_level(logging.WARNING, logger="pimd.loop"):
        asyncio.run(loop.run(20))
        assert not loop.request("walk")
    assert loop.safety.trips == [] and loop.modes.mode == Mode.HOLD
    assert "waiting for usable terrain heights" in caplog.text and "request 'walk' refused" in caplog.text

    gate.open = True
    asyncio.run(loop.run(2))
    assert loop.heights_ready and loop.request("walk") and loop.modes.mode == Mode.WALK

    gate.open = False  # the map goes away after it was there: a fault, latched; no step on nan heights
    asyncio.run(loop.run(3))
    assert [t.monitor for t in loop.safety.trips] == ["perception_stale", "perception_invalid", "nan_heights"]
    assert loop.safety.reaction == Reaction.STOP and not loop.request("walk")
    assert loop.last_command.kp is loop.modes.stand_kp  # the hold pose, not a policy step


class Prior(Gate):
    """The inner source's samples, a share of them on ground the map only assumes."""

    def __init__(self, inner, assumed):
        super().__init__(inner)
        self.open, self.assumed = True, assumed

    def sample(self) -> HeightSample:
        h = self.inner.sample()
        return HeightSample(z=h.z, base_z=h.base_z, age_s=h.age_s, valid_fraction=1.0, assumed_fraction=self.assumed)


def test_heights_on_the_start_up_prior_are_usable_and_say_so(tmp_path, caplog):
    robot = load_robot_config("h1")
    policy = load_policy(quiet_pim_artifacts(robot, tmp_path / "h1_pim")[0])
    for assumed, warned in ((0.75, True), (0.0, False)):
        loop, _ = build_emulated_loop(robot, make_terrain("flat"), policy, heights="ground-truth")
        loop.heights = Prior(loop.heights, assumed)
        loop.modes.enter(Mode.HOLD, 0.0, "test")
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="pimd.loop"):
            asyncio.run(loop.run(3))
        assert loop.heights_ready and loop.request("walk") and loop.safety.trips == []
        lines = [r.getMessage() for r in caplog.records if "assumed flat ground" in r.getMessage()]
        assert lines == (["75 % of the terrain heights are the start-up footprint's assumed flat ground, not yet seen "
                          "by the LiDAR (its blind zone around the feet): start the robot on flat ground, with no "
                          "step within about 1.5 m"] if warned else [])
