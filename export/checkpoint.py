"""Read what pimd-export accepts, without ever running code from the file.

- pimd checkpoint: HIMLoco's runner dict (or a bare state dict) plus `contract` (the contract JSON);
- HIMLoco runner checkpoint: `model_state_dict`, `optimizer_state_dict`,
  `estimator_optimizer_state_dict`, `iter`, `infos`, and no contract;
- TorchScript module: HIMLoco's export (`forward(obs_history) -> actions`) or a pimd artifact."""
from __future__ import annotations

import pickletools
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from pimd.contract import TORCHSCRIPT_CONTRACT_FILE, PolicyContract
from pimd.errors import PimdError
from pimd.runtime import torch_archive_kind

CONTRACT_KEY = "contract"
_SCAN_LIMIT = 64 << 20  # bytes of a raw pickle scanned for code calls when torch refuses it


class CheckpointError(PimdError):
    pass


@dataclass
class Source:
    """One input file, loaded: a state dict or a TorchScript module, and its contract if it has one."""

    path: Path
    format: str  # "pimd-checkpoint" | "himloco-runner" | "state-dict" | "torchscript" | "pimd-torchscript"
    state: dict[str, Tensor] | None = None
    module: torch.jit.ScriptModule | None = None
    contract: PolicyContract | None = None
    info: dict[str, Any] = field(default_factory=dict)
    where: str = ""  # how messages name the state dict: "FILE: key 'model_state_dict'"


def make_checkpoint(model: torch.nn.Module, contract: PolicyContract, *, iteration: int = 0,
                    optimizer_state: dict | None = None, estimator_optimizer_state: dict | None = None) -> dict:
    """The project's checkpoint: HIMLoco's runner dict plus the contract; save it with torch.save."""
    return {
        "model_state_dict": model.state_dict(),
        "optimizer_state_dict": optimizer_state or {},
        "estimator_optimizer_state_dict": estimator_optimizer_state or {},
        "iter": iteration,
        "infos": None,
        CONTRACT_KEY: contract.to_json(),
    }


def read_source(path: str | Path) -> Source:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    if path.suffix == ".onnx":
        raise CheckpointError(f"{path}: a .onnx file; pimd-export reads checkpoints and TorchScript modules "
                              f"(--inspect shows an ONNX artifact)")
    if torch_archive_kind(path) == "torchscript":
        return _read_torchscript(path)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols before refusing them
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise _load_failure(path, e) from None
    return _read_checkpoint(path, obj)


def _load_failure(path: Path, err: Exception) -> CheckpointError:
    if isinstance(err, OSError):
        return CheckpointError(f"{path}: not readable: {err.strerror or err}")
    text = str(err)
    calls = list(dict.fromkeys(re.findall(r"GLOBAL ([\w.]+)", text) or _raw_pickle_calls(path)))
    if calls:
        foreign = [c for c in calls if not c.startswith(("torch.", "collections.OrderedDict"))]
        return CheckpointError(f"{path}: refused: unpickling it would call code ({', '.join(foreign or calls)}); "
                               f"only tensors and plain containers are loaded (weights_only=True), nothing was run")
    detail = re.search(r"Unsupported [^\n]*", text)  # the useful line of torch's weights-only refusal
    first = detail.group(0) if detail else next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    return CheckpointError(f"{path}: not a torch checkpoint ({type(err).__name__}{': ' + first[:160] if first else ''})")


def _raw_pickle_calls(path: Path) -> list[str]:
    """Callables a plain (non-torch) pickle would import; read with pickletools, never executed."""
    data = path.read_bytes()[:_SCAN_LIMIT]
    calls: list[str] = []
    strings: list[str] = []
    try:
        for op, arg, _ in pickletools.genops(data):
            if op.name in ("GLOBAL", "INST"):
                calls.append(str(arg).replace(" ", "."))
            elif op.name == "STACK_GLOBAL" and len(strings) >= 2:
                calls.append(f"{strings[-2]}.{strings[-1]}")
            elif isinstance(arg, str):
                strings.append(arg)
    except Exception:  # not a pickle, or a truncated one: what was read so far still counts
        pass
    return calls


def _read_checkpoint(path: Path, obj: Any) -> Source:
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: holds a {type(obj).__name__}, expected a dict with key 'model_state_dict'")
    if "model_state_dict" in obj:
        state = obj["model_state_dict"]
        where = f"{path}: key 'model_state_dict'"
        info = {k: obj[k] for k in ("iter",) if k in obj}
    elif "std" in obj:  # a bare state dict, possibly with the contract beside the tensors
        state = {k: v for k, v in obj.items() if k != CONTRACT_KEY}
        where = str(path)
        info = {}
    else:
        keys = ", ".join(map(str, list(obj)[:6]))
        raise CheckpointError(f"{path}: missing key 'model_state_dict' (keys: {keys or 'none'})")
    if not isinstance(state, dict):
        raise CheckpointError(f"{where}: is a {type(state).__name__}, expected a dict of tensors")
    for k, v in state.items():
        if not isinstance(v, Tensor):
            raise CheckpointError(f"{where}: entry '{k}' is a {type(v).__name__}, not a tensor")
    check_finite(state.items(), where)
    contract = None
    if CONTRACT_KEY in obj:
        text = obj[CONTRACT_KEY]
        if not isinstance(text, str):
            raise CheckpointError(f"{path}: key '{CONTRACT_KEY}' is a {type(text).__name__}, expected the contract JSON string")
        contract = PolicyContract.from_json(text, f"{path}: key '{CONTRACT_KEY}'")
    fmt = "pimd-checkpoint" if contract is not None else "himloco-runner" if "model_state_dict" in obj else "state-dict"
    return Source(path, fmt, state=dict(state), contract=contract, info=info, where=where)


def _read_torchscript(path: Path) -> Source:
    files = {TORCHSCRIPT_CONTRACT_FILE: ""}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            module = torch.jit.load(str(path), map_location="cpu", _extra_files=files)
    except Exception as e:
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise CheckpointError(f"{path}: not a loadable TorchScript module ({first[:160]})") from None
    check_finite(list(module.named_parameters()) + list(module.named_buffers()), str(path))
    text = files[TORCHSCRIPT_CONTRACT_FILE]
    contract = None
    if text:
        text = text.decode() if isinstance(text, bytes) else text
        contract = PolicyContract.from_json(text, f"{path}: extra file '{TORCHSCRIPT_CONTRACT_FILE}'")
    return Source(path, "pimd-torchscript" if contract else "torchscript", module=module.eval(), contract=contract,
                  where=str(path))


def check_finite(tensors, where: str) -> None:
    for k, t in tensors:
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            bad = int((~torch.isfinite(t)).sum())
            raise CheckpointError(f"{where}: key '{k}' {tuple(t.shape)} holds NaN or Inf ({bad} of {t.numel()} values)")
