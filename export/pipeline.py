"""Checkpoint -> checked network -> artifacts -> parity report: what `pimd-export` does."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from pimd.contract import PolicyContract
from pimd.errors import ContractError
from pimd.export.artifact import artifact_paths, example_inputs, write_artifacts
from pimd.export.checkpoint import Source, read_source
from pimd.export.contract_source import resolve_contract
from pimd.export.networks import VELOCITY_DIM, PimActorCritic, PimDims, StandPolicy, deployable, dims_from_state_dict
from pimd.export.parity import (ParityError, format_report, random_batches, random_sequence, recorded_batches,
                                recorded_sequence, run_parity, run_sequence_parity)
from pimd.robot_config import ROBOTS, RobotConfig, load_robot_config

DEFAULT_CHECKS = 8
SEQUENCE_STEPS = 256  # a recurrent policy's parity: its state carried this many steps per sequence


@dataclass
class ExportResult:
    onnx_path: Path
    pt_path: Path
    report_path: Path
    report: dict[str, Any]
    contract: PolicyContract


def check_dims(state: dict[str, torch.Tensor], contract: PolicyContract, where: str) -> PimDims:
    """Every size the checkpoint's shapes imply must be the contract's."""
    dims = dims_from_state_dict(state, where)
    one_step, nh, hl = contract.one_step_dim, contract.n_heights, contract.history_length
    plus_h = f" + {nh} heights" if nh else ""

    def shape(key: str) -> tuple[int, ...]:
        return tuple(state[key].shape)

    if dims.one_step != one_step:
        raise ContractError(f"{where}: key 'estimator.target.0.weight' has shape {shape('estimator.target.0.weight')}: "
                            f"input {dims.one_step} != the contract's one_step {one_step} ({contract.n_actions} joints)")
    if dims.n_actions != contract.n_actions:
        raise ContractError(f"{where}: key 'std' has shape {shape('std')}: {dims.n_actions} actions != the contract's "
                            f"{contract.n_actions} joints")
    actor_want = one_step + VELOCITY_DIM + dims.latent + nh
    if dims.actor_in != actor_want:
        raise ContractError(f"{where}: key 'actor.0.weight' has shape {shape('actor.0.weight')}: actor input "
                            f"{dims.actor_in} != one_step {one_step} + {VELOCITY_DIM} + latent {dims.latent}{plus_h} = "
                            f"{actor_want} (contract kind '{contract.kind}')")
    if dims.estimator_in != hl * one_step + nh:
        raise ContractError(f"{where}: key 'estimator.encoder.0.weight' has shape {shape('estimator.encoder.0.weight')}: "
                            f"estimator input {dims.estimator_in} != history {hl} x one_step {one_step}{plus_h} = "
                            f"{hl * one_step + nh} (the checkpoint holds a history of {dims.history_length})")
    return dims


def check_script(module: torch.jit.ScriptModule, contract: PolicyContract, where: str) -> None:
    args = example_inputs(contract, batch=2)
    shapes = ", ".join(f"{n} {list(a.shape)}" for n, a in zip(contract.input_names, args))
    try:
        with torch.no_grad():
            out = module(*args)
    except Exception as e:
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise ContractError(f"{where}: forward({shapes}) fails: {first[:160]}") from None
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (2, contract.n_actions):
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise ContractError(f"{where}: forward({shapes}) gives {got}, the contract needs (2, {contract.n_actions})")


def network_for(src: Source, contract: PolicyContract) -> nn.Module:
    """The eager network the artifacts are made from (and compared against)."""
    if src.module is not None:
        check_script(src.module, contract, src.where)
        return src.module
    assert src.state is not None
    check_dims(src.state, contract, src.where)
    return deployable(PimActorCritic.from_state_dict(src.state, src.where, contract.history_order))


def _limits(contract: PolicyContract, robot: RobotConfig | None):
    if robot is not None:
        return robot.limits
    return load_robot_config(contract.robot).limits if contract.robot in ROBOTS else None


def finish(module: nn.Module, contract: PolicyContract, out_stem: Path, *, checks: int, seed: int,
           recorded: Path | None, robot: RobotConfig | None, title: str,
           stateful: torch.jit.ScriptModule | None = None) -> ExportResult:
    """Write both artifacts, compare them with `module`, write OUT.parity.json; on a parity
    failure the artifacts are removed (nobody should deploy them) and ParityError is raised.
    A recurrent network (`stateful`: the module keeping its state, `module` the same with the state
    explicit) is compared over `checks` random sequences of SEQUENCE_STEPS steps (and the recorded
    one), its state carried."""
    limits = _limits(contract, robot)
    if stateful is not None:
        seqs = {f"random{i}" if checks > 1 else "random": random_sequence(contract, SEQUENCE_STEPS, seed + i, limits)
                for i in range(checks)}
        if recorded is not None:
            seqs["recorded"] = recorded_sequence(recorded, contract)
    else:
        sources = {"random": random_batches(contract, checks, seed, limits)}
        if recorded is not None:
            sources["recorded"] = recorded_batches(recorded, contract)
    onnx_path, pt_path = write_artifacts(module, contract, out_stem, stateful)
    report = (run_sequence_parity(stateful, contract, onnx_path, pt_path, seqs) if stateful is not None
              else run_parity(module, contract, onnx_path, pt_path, sources))
    report["artifacts"] = {"onnx": str(onnx_path), "torchscript": str(pt_path)}
    report_path = onnx_path.with_suffix(".parity.json")
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report, title))
    if not report["passed"]:
        onnx_path.unlink()
        pt_path.unlink()
        w = report["max_abs_diff"]
        raise ParityError(f"{out_stem}: parity failed: max |diff| torchscript {w['torchscript']:.3g}, onnx {w['onnx']:.3g}, "
                          f"{report['max_scaled_diff']:.3g} relative to max(1, |action|) > {report['tolerance']:g} "
                          f"(report {report_path}; artifacts removed)")
    return ExportResult(onnx_path, pt_path, report_path, report, contract)


def default_out(path: Path) -> Path:
    return path.with_name(path.stem + "_policy")


def export_policy(path: str | Path, out_stem: str | Path | None = None, *, robot: str | None = None,
                  contract_file: str | Path | None = None, checks: int = DEFAULT_CHECKS, seed: int = 0,
                  recorded: str | Path | None = None) -> ExportResult:
    path = Path(path)
    cfg = load_robot_config(robot) if robot is not None else None
    src = read_source(path)
    out = Path(out_stem) if out_stem is not None else default_out(path)
    if path.resolve() in {p.resolve() for p in artifact_paths(out)}:
        raise ContractError(f"{path}: the output {out} would overwrite the input; choose another -o")
    if src.state is not None:
        kind = "pim" if dims_from_state_dict(src.state, src.where).perceptive else "him"
    else:
        kind = "him"  # a TorchScript module without a contract: HIMLoco's blind export
    contract = resolve_contract(src.contract, str(path), kind=kind, robot=cfg, contract_file=contract_file)
    if src.contract is None and contract_file is None:  # a HIMLoco checkpoint: nothing says how it was trained
        print(f"note: {path.name} carries no contract: its default pose, gains, action and observation scales, history "
              f"and height grid are the {contract.robot} robot config's; check them against the training config, or "
              f"give --contract FILE.yaml")
    module = network_for(src, contract)
    return finish(module, contract, out, checks=checks, seed=seed, robot=cfg,
                  recorded=Path(recorded) if recorded is not None else None,
                  title=f"{path.name} ({src.format}, {contract.robot} {contract.kind})")


def stand_contract(robot: RobotConfig) -> PolicyContract:
    """Blind contract of kind 'stand' with the stand gains: the daemon's bundled default policy."""
    base = PolicyContract.for_robot(robot, "stand", gains="stand")
    return dataclasses.replace(base, heights=None, input_names=("obs_history",))


def export_stand(robot: str, out_stem: str | Path, *, checks: int = DEFAULT_CHECKS, seed: int = 0) -> ExportResult:
    cfg = load_robot_config(robot)
    contract = stand_contract(cfg)
    return finish(StandPolicy(contract.n_actions).eval(), contract, Path(out_stem), checks=checks, seed=seed,
                  recorded=None, robot=cfg, title=f"stand ({cfg.robot})")


def export_foreign(path: str | Path, out_stem: str | Path, *, robot: str, source: str,
                   deploy_config: str | Path | None = None, description: str | Path | None = None,
                   gait_period: float | None = None, checks: int = DEFAULT_CHECKS, seed: int = 0,
                   recorded: str | Path | None = None) -> ExportResult:
    """A TorchScript policy from another trainer (`source`: 'unitree-rl-gym' with its deploy yaml,
    or 'torchscript' with a policy description) -> pimd's artifacts with its contract."""
    from pimd.export.description import load_description
    from pimd.export.foreign import check_module, explicit_state, recurrent_spec
    from pimd.export.unitree_deploy import GAIT_PERIOD_S, read_deploy_yaml

    path, out = Path(path), Path(out_stem)
    cfg = load_robot_config(robot)
    src = read_source(path)
    if src.module is None:
        raise ContractError(f"{path}: a {src.format}, not a TorchScript module: --from {source} imports the "
                            "TorchScript file the trainer exported")
    if path.resolve() in {p.resolve() for p in artifact_paths(out)}:
        raise ContractError(f"{path}: the output {out} would overwrite the input; choose another -o")
    if source == "unitree-rl-gym":
        desc = read_deploy_yaml(deploy_config, cfg, GAIT_PERIOD_S if gait_period is None else gait_period)
        said = f"{deploy_config}: num_obs {desc.one_step_dim}, num_actions {len(desc.joints)}"
    else:
        desc = load_description(description)
        if gait_period is not None:
            if desc.gait_period is None:
                raise ContractError(f"--gait-period {gait_period}: {description} has no gait_clock term")
            desc = dataclasses.replace(desc, gait_period=gait_period)
        said = f"{description}: {desc.one_step_dim} observations, {len(desc.joints)} joints"
    rec = recurrent_spec(src.module, str(path))
    check_module(src.module, desc.one_step_dim * desc.observation.history, len(desc.joints), str(path), said)
    contract, notes = desc.contract(cfg, str(deploy_config or description), rec)
    for note in notes:
        print(f"note: {note}")
    module = explicit_state(src.module, rec) if rec is not None else src.module
    return finish(module.eval(), contract, out, checks=checks, seed=seed, robot=cfg,
                  recorded=Path(recorded) if recorded is not None else None,
                  stateful=src.module if rec is not None else None,
                  title=f"{path.name} ({source}{', ' + rec.kind.upper() if rec else ''}, {cfg.robot})")
