"""Where an export's contract comes from: embedded in the checkpoint, the robot's defaults
(`--robot`), a YAML file (`--contract`, the contract's fields; with `--robot` only the fields
that differ from the defaults are needed), or both."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from pimd.contract import PolicyContract
from pimd.errors import ConfigError, ContractError
from pimd.input_files import read_text
from pimd.robot_config import RobotConfig
from pimd.typed_config import from_dict, parse_yaml, to_dict


def read_contract_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    text = read_text(path, "contract file")
    data = parse_yaml(text, str(path))
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of contract fields, got {type(data).__name__}")
    return data


def contract_yaml(contract: PolicyContract) -> str:
    """The YAML form `--contract` reads (also what --inspect prints)."""
    return yaml.safe_dump(to_dict(contract), sort_keys=False, default_flow_style=None, width=120)


def _overlay(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = {**base[k], **v} if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def first_difference(a: PolicyContract, b: PolicyContract) -> str | None:
    da, db = to_dict(a), to_dict(b)
    for k in da:
        if da[k] != db[k]:
            return f"field '{k}': {str(da[k])[:80]} vs {str(db[k])[:80]}"
    return None


def resolve_contract(embedded: PolicyContract | None, where: str, *, kind: str,
                     robot: RobotConfig | None = None, contract_file: str | Path | None = None) -> PolicyContract:
    """`kind` is what the network looks like ('pim' or 'him'), used for the robot's defaults."""
    given = None
    if contract_file is not None:
        data = read_contract_yaml(contract_file)
        if robot is not None:
            base = to_dict(PolicyContract.for_robot(robot, data.get("kind", kind)))
            data = _overlay(base, data)
        given = from_dict(PolicyContract, data, str(contract_file))
    elif robot is not None and embedded is None:
        given = PolicyContract.for_robot(robot, kind)
    if embedded is not None and given is not None:
        diff = first_difference(embedded, given)
        if diff:
            raise ContractError(f"{where}: the embedded contract and {contract_file} differ in {diff}")
    contract = embedded or given
    if contract is None:
        raise ContractError(f"{where}: carries no contract: give --robot h1|gr1 and/or --contract FILE.yaml")
    if robot is not None:
        contract.check_against(robot, where)
    return contract
