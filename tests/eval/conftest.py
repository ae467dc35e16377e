"""pimd-eval's tests: the fault injectors of tests/fault, the H1 and its stand policy, and exported
policies whose every action is NaN (a diverging network)."""
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "fault"))  # fault_injectors (importlib mode)

from pimd.cli import default_policy  # noqa: E402
from pimd.export.artifact import write_artifacts  # noqa: E402
from pimd.export.pipeline import stand_contract  # noqa: E402
from pimd.robot_config import load_robot_config  # noqa: E402
from pimd.runtime import load_policy  # noqa: E402


class NanPolicy(torch.nn.Module):
    def __init__(self, n_actions: int):
        super().__init__()
        self.n_actions = n_actions

    def forward(self, obs_history: torch.Tensor) -> torch.Tensor:
        return torch.full_like(obs_history[:, :self.n_actions], float("nan"))


@pytest.fixture(scope="session")
def h1():
    return load_robot_config("h1")


@pytest.fixture(scope="session")
def h1_stand():
    return load_policy(default_policy("h1"))


@pytest.fixture(scope="session")
def nan_policy_file(h1, tmp_path_factory):
    """An exported H1 policy (stand contract) that outputs NaN: it loads and passes the start-up probe."""
    contract = stand_contract(h1)
    stem = tmp_path_factory.mktemp("nan") / "h1_nan"
    onnx_path, _ = write_artifacts(NanPolicy(contract.n_actions).eval(), contract, stem)
    return onnx_path
