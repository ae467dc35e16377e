"""Load an exported policy (ONNX Runtime by default, TorchScript on request) with its contract."""
from __future__ import annotations

import zipfile
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from pimd.contract import ONNX_CONTRACT_KEY, TORCHSCRIPT_CONTRACT_FILE, PolicyContract
from pimd.errors import ContractError


class Policy(ABC):
    """One network behind `act`; the contract says what it expects."""

    def __init__(self, contract: PolicyContract, path: Path, backend: str):
        self.contract = contract
        self.path = path
        self.backend = backend

    @abstractmethod
    def act(self, obs_history: np.ndarray, heights: np.ndarray | None = None) -> np.ndarray:
        """One observation (float32, flat) -> raw actions (n,), before scaling. A recurrent policy
        carries its state from one call to the next."""

    def reset(self) -> None:
        """Zero the recurrent state (the loop calls it on every entry into walk); nothing for a
        feed-forward network."""


class OnnxPolicy(Policy):
    def __init__(self, path: Path, threads: int = 1):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise ContractError(f"{path}: not a loadable ONNX model: {str(e).splitlines()[0]}") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if ONNX_CONTRACT_KEY not in meta:
            raise ContractError(f"{path}: ONNX metadata has no '{ONNX_CONTRACT_KEY}': export it with pimd-export")
        super().__init__(PolicyContract.from_json(meta[ONNX_CONTRACT_KEY], str(path)), path, "onnx")
        inputs = {i.name: i.shape for i in self.session.get_inputs()}
        _check_io(self.contract, path, inputs, [o.name for o in self.session.get_outputs()])
        self._feed: dict[str, np.ndarray] = {}
        rec = self.contract.recurrent
        # the state the network returns goes back in on the next call: outputs name -> input name
        self._carry = [] if rec is None else list(zip(rec.outputs, rec.inputs))
        self._outputs = list(self.contract.output_names)
        self.reset()

    def reset(self) -> None:
        rec = self.contract.recurrent
        for _, name in self._carry:
            self._feed[name] = np.zeros((rec.layers, 1, rec.size), dtype=np.float32)

    def act(self, obs_history: np.ndarray, heights: np.ndarray | None = None) -> np.ndarray:
        self._feed["obs_history"] = obs_history.reshape(1, -1)
        if heights is not None:
            self._feed["heights"] = heights.reshape(1, -1)
        out = self.session.run(self._outputs, self._feed)
        for k, (_, name) in enumerate(self._carry, start=1):
            self._feed[name] = out[k]
        return out[0][0]


class TorchScriptPolicy(Policy):
    def __init__(self, path: Path, threads: int = 1):
        import torch

        torch.set_num_threads(threads)
        files = {TORCHSCRIPT_CONTRACT_FILE: ""}
        try:
            self.module = torch.jit.load(str(path), map_location="cpu", _extra_files=files)
        except Exception as e:
            raise ContractError(f"{path}: {_not_torchscript(path, e)}") from None
        if not files[TORCHSCRIPT_CONTRACT_FILE]:
            raise ContractError(f"{path}: TorchScript has no extra file '{TORCHSCRIPT_CONTRACT_FILE}': export it with pimd-export")
        text = files[TORCHSCRIPT_CONTRACT_FILE]
        super().__init__(PolicyContract.from_json(text.decode() if isinstance(text, bytes) else text, str(path)), path, "torchscript")
        self.module.eval()
        self._torch = torch
        # a recurrent TorchScript policy keeps its state inside (unitree_rl_gym's form) and zeroes it here
        self._reset_memory = None
        if self.contract.recurrent is not None:
            if not hasattr(self.module, "reset_memory"):
                raise ContractError(f"{path}: the contract says the network is recurrent, but the TorchScript module "
                                    "has no reset_memory() to zero its state")
            self._reset_memory = self.module.reset_memory
            self.reset()

    def reset(self) -> None:
        if self._reset_memory is not None:
            self._reset_memory()

    def act(self, obs_history: np.ndarray, heights: np.ndarray | None = None) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode():
            args = [torch.from_numpy(obs_history.reshape(1, -1))]
            if heights is not None:
                args.append(torch.from_numpy(heights.reshape(1, -1)))
            return self.module(*args)[0].numpy()


def torch_archive_kind(path: Path) -> str | None:
    """'torchscript' (a scripted module: its archive has constants.pkl), 'checkpoint' (torch.save)
    or None (not a zip archive): what torch's own load errors do not say plainly."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError):
        return None
    return "torchscript" if any(n == "constants.pkl" or n.endswith("/constants.pkl") for n in names) else "checkpoint"


def _not_torchscript(path: Path, e: Exception) -> str:
    """Why torch.jit.load refused `path`, in the user's terms: torch's own message for a training
    checkpoint says the file is corrupted."""
    kind = torch_archive_kind(path)
    if kind is None:
        return "not a TorchScript module (not even a zip archive)"
    if kind == "checkpoint":
        return "a torch checkpoint (torch.save), not an exported policy: turn it into one with pimd-export"
    return f"not a loadable TorchScript module: {str(e).splitlines()[0]}"


def _check_io(contract: PolicyContract, path: Path, inputs: dict[str, list], outputs: list[str]) -> None:
    if list(inputs) != list(contract.input_names):
        raise ContractError(f"{path}: network inputs {list(inputs)} differ from the contract's {list(contract.input_names)}")
    sizes = {"obs_history": contract.obs_history_dim, "heights": contract.n_heights}
    if contract.recurrent is not None:
        sizes.update({name: contract.recurrent.size for name in contract.state_inputs})
    for name, shape in inputs.items():
        if isinstance(shape[-1], int) and shape[-1] != sizes[name]:
            raise ContractError(f"{path}: input '{name}' has size {shape[-1]}, the contract says {sizes[name]}")
    want = list(contract.output_names)
    if outputs[:len(want)] != want:
        raise ContractError(f"{path}: network outputs are {outputs[:len(want)]}, expected {want}")


def probe(policy: Policy) -> None:
    """One step on zeros before the policy is used: its output must be the contract's actions, one
    float per policy joint (the tick's compiled loops write one target per action). A network
    exported for another joint set fails here, not on the robot's first walk tick."""
    c = policy.contract
    obs = np.zeros(c.obs_history_dim, dtype=np.float32)
    heights = np.zeros(c.n_heights, dtype=np.float32) if c.heights is not None else None
    try:
        out = np.asarray(policy.act(obs, heights))
        policy.reset()  # the probe's step must not become the first walk's memory
    except Exception as e:
        raise ContractError(f"{policy.path}: the network does not run on the contract's inputs: "
                            f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}") from None
    if out.shape != (c.n_actions,) or out.dtype.kind != "f":
        raise ContractError(f"{policy.path}: output 'actions' is {out.dtype} of shape {out.shape} per step, "
                            f"the contract has {c.n_actions} actions (float)")


def load_policy(path: str | Path, backend: str | None = None, threads: int = 1) -> Policy:
    """`backend`: 'onnx' or 'torchscript'; by default from the file suffix (.onnx / .pt). The
    policy is probed once (`probe`) before it is handed out."""
    path = Path(path)
    if path.is_dir():
        raise ContractError(f"{path}: is a folder, not a policy file (.onnx or .pt)")
    if not path.is_file():
        raise ContractError(f"{path}: policy file not found")
    try:  # the runtimes' own errors for an unreadable file blame its format
        with open(path, "rb") as f:
            f.read(1)
    except OSError as e:
        raise ContractError(f"{path}: policy file not readable: {e.strerror or e}") from None
    backend = backend or ("torchscript" if path.suffix == ".pt" else "onnx")
    if backend == "onnx":
        policy: Policy = OnnxPolicy(path, threads)
    elif backend == "torchscript":
        policy = TorchScriptPolicy(path, threads)
    else:
        raise ContractError(f"unknown policy backend '{backend}' (known: onnx, torchscript)")
    probe(policy)
    return policy
