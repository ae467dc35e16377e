"""`pimd-export --inspect`: what a checkpoint or an artifact is, its sizes and its contract."""
from __future__ import annotations

import dataclasses
from pathlib import Path

from pimd.contract import ONNX_CONTRACT_KEY, PolicyContract
from pimd.errors import ContractError
from pimd.export.checkpoint import read_source
from pimd.export.contract_source import contract_yaml
from pimd.export.networks import dims_from_state_dict


def _contract_lines(contract: PolicyContract | None, none_text: str) -> list[str]:
    if contract is None:
        return [f"contract: none ({none_text})"]
    return ["contract:"] + ["  " + ln for ln in contract_yaml(contract).splitlines()]


def load_onnx(path: Path):
    """The checked ONNX model, or one line saying why the file is not one."""
    import onnx

    try:
        model = onnx.load(str(path))
        onnx.checker.check_model(model)
    except Exception as e:
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), "")
        raise ContractError(f"{path}: not a loadable ONNX model ({type(e).__name__}: {first[:120]})") from None
    return model


def describe_onnx(path: Path) -> str:
    model = load_onnx(path)

    def shape(v) -> list:
        return [d.dim_param or d.dim_value for d in v.type.tensor_type.shape.dim]

    meta = {p.key: p.value for p in model.metadata_props}
    contract = PolicyContract.from_json(meta[ONNX_CONTRACT_KEY], str(path)) if ONNX_CONTRACT_KEY in meta else None
    lines = [f"{path}: ONNX model (opset {', '.join(str(o.version) for o in model.opset_import)})"]
    lines += [f"  input  {i.name} {shape(i)}" for i in model.graph.input]
    lines += [f"  output {o.name} {shape(o)}" for o in model.graph.output]
    lines.append(f"  metadata keys: {', '.join(meta) or 'none'}")
    return "\n".join(lines + _contract_lines(contract, "not a pimd artifact"))


def describe(path: str | Path) -> str:
    path = Path(path)
    if path.suffix == ".onnx" and path.is_file():
        return describe_onnx(path)
    src = read_source(path)
    lines = [f"{path}: {src.format}"]
    if src.module is not None:
        n = sum(p.numel() for p in src.module.parameters())
        lines.append(f"  forward: {src.module.forward.schema}")
        lines.append(f"  parameters: {n}")
    else:
        assert src.state is not None
        dims = dims_from_state_dict(src.state, src.where)
        lines += [f"  iteration: {src.info['iter']}"] if "iter" in src.info else []
        lines.append(f"  network: {'PIM (perceptive)' if dims.perceptive else 'HIM (blind)'}")
        lines += [f"  {k}: {v}" for k, v in dataclasses.asdict(dims).items()]
        lines.append(f"  estimator_in: {dims.estimator_in}  actor_in: {dims.actor_in}")
    return "\n".join(lines + _contract_lines(src.contract, "export with --robot and/or --contract"))
