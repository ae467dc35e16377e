"""TorchScript policies from other trainers, as they are: a feed-forward module, or a recurrent one
that keeps its state in buffers (rsl_rl/unitree_rl_gym's PolicyExporterLSTM: `memory` an LSTM or
GRU, `actor` an MLP, buffers `hidden_state` (and `cell_state`), `reset_memory()`).

The TorchScript artifact is the module itself (state inside); the ONNX artifact is the same
weights with the state as explicit inputs and outputs, so ONNX Runtime's caller carries it."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from pimd.contract import Recurrent
from pimd.errors import ContractError


def recurrent_spec(module: torch.jit.ScriptModule, where: str) -> Recurrent | None:
    """The state a module keeps, read from its buffers; None for a feed-forward module."""
    buffers = dict(module.named_buffers())
    if "hidden_state" not in buffers:
        return None
    memory = getattr(module, "memory", None)
    kind = {"LSTM": "lstm", "GRU": "gru"}.get(getattr(memory, "original_name", ""))
    if kind is None or not hasattr(module, "actor") or not hasattr(module, "reset_memory"):
        raise ContractError(f"{where}: keeps a hidden_state buffer but is not the recurrent form pimd imports "
                            "(submodules 'memory' (LSTM or GRU) and 'actor', method reset_memory())")
    h = buffers["hidden_state"]
    if h.dim() != 3 or (kind == "lstm" and tuple(buffers.get("cell_state", torch.empty(0)).shape) != tuple(h.shape)):
        raise ContractError(f"{where}: recurrent state buffers hidden_state {tuple(h.shape)} / cell_state "
                            f"{tuple(buffers['cell_state'].shape) if 'cell_state' in buffers else 'missing'}: "
                            "expected [layers, 1, size] each")
    return Recurrent(kind=kind, layers=int(h.shape[0]), size=int(h.shape[2]))


class _ExplicitLSTM(nn.Module):
    """forward(obs, h_in, c_in) -> (actions, h_out, c_out): the stateful module's arithmetic."""

    def __init__(self, memory: nn.LSTM, actor: torch.jit.ScriptModule):
        super().__init__()
        self.memory, self.actor = memory, actor

    def forward(self, obs: Tensor, h_in: Tensor, c_in: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        out, (h, c) = self.memory(obs.unsqueeze(0), (h_in, c_in))
        return self.actor(out.squeeze(0)), h, c


class _ExplicitGRU(nn.Module):
    """forward(obs, h_in) -> (actions, h_out)."""

    def __init__(self, memory: nn.GRU, actor: torch.jit.ScriptModule):
        super().__init__()
        self.memory, self.actor = memory, actor

    def forward(self, obs: Tensor, h_in: Tensor) -> tuple[Tensor, Tensor]:
        out, h = self.memory(obs.unsqueeze(0), h_in)
        return self.actor(out.squeeze(0)), h


def explicit_state(module: torch.jit.ScriptModule, rec: Recurrent) -> torch.jit.ScriptModule:
    """The recurrent module with its state as inputs and outputs, scripted (the ONNX exporter
    traces into a ScriptModule's submodules only from a scripted parent)."""
    weights = {k[len("memory."):]: v for k, v in module.state_dict().items() if k.startswith("memory.")}
    n_in = weights["weight_ih_l0"].shape[1]
    memory = (nn.LSTM if rec.kind == "lstm" else nn.GRU)(n_in, rec.size, rec.layers)
    memory.load_state_dict(weights)
    wrapper = (_ExplicitLSTM if rec.kind == "lstm" else _ExplicitGRU)(memory, module.actor)
    return torch.jit.script(wrapper.eval())


def check_module(module: torch.jit.ScriptModule, n_obs: int, n_actions: int, where: str, said: str) -> None:
    """One step on zeros: the module takes [1, n_obs] and gives [1, n_actions], as `said` says."""
    try:
        with torch.no_grad():
            out = module(torch.zeros(1, n_obs))
    except Exception as e:
        first = next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)
        raise ContractError(f"{where}: the module does not take {n_obs} observations ({said}): {first[:160]}") from None
    finally:
        if hasattr(module, "reset_memory"):
            module.reset_memory()
    if not isinstance(out, Tensor) or tuple(out.shape) != (1, n_actions):
        got = tuple(out.shape) if isinstance(out, Tensor) else type(out).__name__
        raise ContractError(f"{where}: the module gives {got} for one observation; {said} needs (1, {n_actions})")
