"""Builders for the checkpoints the export tests feed to pimd-export."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from pimd.contract import PolicyContract
from pimd.export.checkpoint import make_checkpoint
from pimd.export.networks import PimActorCritic, PimDims
from pimd.robot_config import load_robot_config

CRITIC_OBS = 300


class Kit:
    def __init__(self, tmp: Path):
        self.tmp = tmp

    @staticmethod
    def contract(robot: str, kind: str = "pim", order: str = "newest_first") -> PolicyContract:
        c = PolicyContract.for_robot(load_robot_config(robot), kind)
        return dataclasses.replace(c, history_order=order)

    @staticmethod
    def model(contract: PolicyContract, seed: int = 0, **dims) -> PimActorCritic:
        torch.manual_seed(seed)
        d = PimDims(one_step=contract.one_step_dim, history_length=contract.history_length,
                    n_actions=contract.n_actions, critic_obs=CRITIC_OBS, n_heights=contract.n_heights, **dims)
        return PimActorCritic(d, contract.history_order).eval()

    def save(self, name: str, obj) -> Path:
        path = self.tmp / name
        torch.save(obj, path)
        return path

    def pimd_checkpoint(self, name: str, model: PimActorCritic, contract: PolicyContract) -> Path:
        return self.save(name, make_checkpoint(model, contract, iteration=7))

    def himloco_checkpoint(self, name: str, model: PimActorCritic) -> Path:
        """HIMLoco's runner dict, with real Adam states, no contract."""
        opt = torch.optim.Adam([p for n, p in model.named_parameters() if not n.startswith("estimator")], lr=1e-3)
        est_opt = torch.optim.Adam(model.estimator.parameters(), lr=1e-3)
        return self.save(name, {"model_state_dict": model.state_dict(), "optimizer_state_dict": opt.state_dict(),
                                "estimator_optimizer_state_dict": est_opt.state_dict(), "iter": 1500, "infos": None})

    @staticmethod
    def observation(contract: PolicyContract, seed: int = 1) -> tuple[np.ndarray, np.ndarray | None]:
        rng = np.random.default_rng(seed)
        obs = rng.uniform(-1, 1, contract.obs_history_dim).astype(np.float32)
        heights = rng.uniform(-1, 1, contract.n_heights).astype(np.float32) if contract.heights else None
        return obs, heights

    @staticmethod
    def eager_actions(model: PimActorCritic, obs: np.ndarray, heights: np.ndarray | None) -> np.ndarray:
        with torch.no_grad():
            h = None if heights is None else torch.from_numpy(heights)[None]
            return model.act_inference(torch.from_numpy(obs)[None], h)[0].numpy()


@pytest.fixture
def kit(tmp_path: Path) -> Kit:
    return Kit(tmp_path)

