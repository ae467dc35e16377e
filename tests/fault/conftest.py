"""Shared warm-up for the fault tests: the H1 stood up once (hoist lowered and let go), and the
two policies the runs use. Each test copies the standing emulator, so no run waits for a
stand-up of its own."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # fault_injectors, fault_harness (importlib mode)

from fault_harness import pim_policy, stand_alone  # noqa: E402
from pimd.cli import default_policy  # noqa: E402
from pimd.robot_config import load_robot_config  # noqa: E402
from pimd.runtime import load_policy  # noqa: E402
from pimd.terrain import make_terrain  # noqa: E402


@pytest.fixture(scope="session")
def robot():
    return load_robot_config("h1")


@pytest.fixture(scope="session")
def stand_policy():
    return load_policy(default_policy("h1"))


@pytest.fixture(scope="session")
def perceptive_policy(robot, tmp_path_factory):
    return pim_policy(robot, tmp_path_factory.mktemp("pim"))


@pytest.fixture(scope="session")
def standing(robot, stand_policy):
    return stand_alone(robot, make_terrain("flat"), stand_policy)
