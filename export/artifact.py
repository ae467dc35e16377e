"""Write a policy network as the two deployable artifacts, each carrying its contract:
OUT.onnx (contract JSON in metadata_props plus the flat keys other stacks read) and
OUT.pt (TorchScript, contract JSON as an extra file)."""
from __future__ import annotations

import warnings
from pathlib import Path

import onnx
import torch
from torch import nn

from pimd.contract import ONNX_CONTRACT_KEY, TORCHSCRIPT_CONTRACT_FILE, PolicyContract
from pimd.errors import ContractError

ONNX_OPSET = 17


def artifact_paths(out_stem: str | Path) -> tuple[Path, Path]:
    """OUT -> (OUT.onnx, OUT.pt); a given .onnx/.pt suffix is dropped first."""
    stem = Path(out_stem)
    if stem.suffix in (".onnx", ".pt"):
        stem = stem.with_suffix("")
    return stem.with_name(stem.name + ".onnx"), stem.with_name(stem.name + ".pt")


def example_inputs(contract: PolicyContract, batch: int = 1) -> tuple[torch.Tensor, ...]:
    """Zeros for every network input; a recurrent state is [layers, batch, size]."""
    sizes = {"obs_history": contract.obs_history_dim, "heights": contract.n_heights}
    rec = contract.recurrent
    return tuple(torch.zeros(rec.layers, batch, rec.size) if name in contract.state_inputs
                 else torch.zeros(batch, sizes[name]) for name in contract.input_names)


def onnx_metadata(contract: PolicyContract) -> dict[str, str]:
    """The contract JSON, plus comma-separated flat keys in the form mjlab-style consumers read."""
    def floats(v: tuple[float, ...]) -> str:
        return ",".join(repr(float(x)) for x in v)

    return {
        ONNX_CONTRACT_KEY: contract.to_json(),
        "joint_names": ",".join(contract.joint_names),
        "joint_stiffness": floats(contract.kp),
        "joint_damping": floats(contract.kd),
        "default_joint_pos": floats(contract.default_joint_pos),
        "action_scale": floats(contract.action_scale),
        "observation_names": ",".join(contract.observation_names()),
    }


def script(module: nn.Module) -> torch.jit.ScriptModule:
    if isinstance(module, torch.jit.ScriptModule):
        return module
    try:
        return torch.jit.script(module.eval())
    except Exception as e:  # a network this exporter cannot script is a bug, not bad input
        raise RuntimeError(f"cannot script {type(module).__name__}: {e}") from e


def write_artifacts(module: nn.Module, contract: PolicyContract, out_stem: str | Path,
                    stateful: torch.jit.ScriptModule | None = None) -> tuple[Path, Path]:
    """Write OUT.onnx and OUT.pt for `module` (forward(*contract.input_names) -> actions, or
    (actions, *state) for a recurrent contract). A recurrent network's TorchScript artifact is
    `stateful`, the module that keeps its state inside. Both take float32 inputs with a dynamic
    batch dimension (a recurrent state's second)."""
    contract.validate(str(out_stem), "")
    onnx_path, pt_path = artifact_paths(out_stem)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    args = example_inputs(contract)
    with torch.no_grad():
        out = module(*args)
    out = out[0] if isinstance(out, tuple) else out
    if tuple(out.shape) != (1, contract.n_actions):
        raise ContractError(f"{out_stem}: the network gives actions of shape {tuple(out.shape)}, "
                            f"the contract needs (1, {contract.n_actions})")
    names = list(contract.input_names) + list(contract.output_names)
    with warnings.catch_warnings():
        # TorchScript and the TorchScript-based ONNX exporter announce their deprecation on every call.
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")
        warnings.filterwarnings("ignore", message="no signature found for")  # a ScriptModule input: harmless
        # the LSTM's initial state is an input of the graph, which is what this warning asks for
        warnings.filterwarnings("ignore", message="Exporting a model to ONNX with a batch_size other than 1")
        torch.jit.save(stateful if stateful is not None else script(module), str(pt_path),
                       _extra_files={TORCHSCRIPT_CONTRACT_FILE: contract.to_json()})
        state = {*contract.state_inputs, *contract.output_names[1:]}
        torch.onnx.export(module.eval(), args, str(onnx_path), dynamo=False, opset_version=ONNX_OPSET,
                          input_names=list(contract.input_names), output_names=list(contract.output_names),
                          dynamic_axes={n: {1 if n in state else 0: "batch"} for n in names}, do_constant_folding=True)
    model = onnx.load(str(onnx_path))
    onnx.helper.set_model_props(model, onnx_metadata(contract))
    onnx.checker.check_model(model)
    onnx.save(model, str(onnx_path))
    return onnx_path, pt_path
