"""A perceptive PIM network with random weights and near-zero output, exported with stand
gains: the robot keeps standing while the whole walk path (estimator, heights, actor) runs.
For benchmarks and fault tests of the daemon, never for walking."""
from __future__ import annotations

from pathlib import Path

import torch

from pimd.contract import PolicyContract
from pimd.export.artifact import write_artifacts
from pimd.export.networks import PimActorCritic, PimDims, deployable
from pimd.robot_config import RobotConfig

PRIVILEGED_EXTRA = 3 + 3 + 187  # linear velocity, disturbance, 187 critic heights (HIMLoco's layout)


def quiet_pim_artifacts(robot: RobotConfig, out_stem: str | Path, seed: int = 0) -> tuple[Path, Path]:
    """(onnx, torchscript) paths of the exported network."""
    contract = PolicyContract.for_robot(robot, "pim", gains="stand")
    torch.manual_seed(seed)
    dims = PimDims(one_step=contract.one_step_dim, history_length=contract.history_length,
                   n_actions=contract.n_actions, critic_obs=contract.one_step_dim + PRIVILEGED_EXTRA,
                   n_heights=contract.n_heights)
    model = PimActorCritic(dims, contract.history_order)
    with torch.no_grad():
        model.actor[-1].weight.mul_(1e-3)
        model.actor[-1].bias.zero_()
    return write_artifacts(deployable(model).eval(), contract, out_stem)
