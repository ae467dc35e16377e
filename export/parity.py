"""Parity of an export: the eager network vs the TorchScript artifact vs the ONNX Runtime session,
on observation batches drawn within realistic ranges (and recorded ones when given)."""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from pimd.contract import ONNX_CONTRACT_KEY, TORCHSCRIPT_CONTRACT_FILE, PolicyContract
from pimd.errors import PimdError
from pimd.robot_config import JointLimits

TOLERANCE = 1e-5
BATCH = 16
Batch = dict[str, np.ndarray]

# Raw (unscaled) ranges of the one-step terms; joint positions come from the limits.
_COMMAND_RANGE = np.array([1.0, 0.5, 1.0])  # vx, vy m/s, yaw rate rad/s
_ANG_VEL = 2.0  # rad/s
_JOINT_VEL = 4.0  # rad/s
_ACTION = 1.5  # raw policy output
_TILT = 0.4  # max horizontal component of the unnormalised gravity direction
_JOINT_SPAN = 0.5  # rad around the default when no limits are known


class ParityError(PimdError):
    pass


def _term_values(name: str, dim: int, b: int, rng: np.random.Generator, contract: PolicyContract,
                 limits: dict[str, JointLimits] | None) -> np.ndarray:
    if name == "commands":
        return rng.uniform(-1, 1, (b, dim)) * _COMMAND_RANGE[:dim]
    if name == "base_ang_vel":
        return rng.uniform(-_ANG_VEL, _ANG_VEL, (b, dim))
    if name == "projected_gravity":
        g = np.concatenate([rng.uniform(-_TILT, _TILT, (b, 2)), -np.ones((b, 1))], axis=1)
        return g / np.linalg.norm(g, axis=1, keepdims=True)
    if name == "joint_pos":
        default = np.asarray(contract.default_joint_pos)
        if limits is None:
            lo, hi = default - _JOINT_SPAN, default + _JOINT_SPAN
        else:
            lo = np.array([limits[j].lower for j in contract.joint_names])
            hi = np.array([limits[j].upper for j in contract.joint_names])
        return rng.uniform(lo, hi, (b, dim)) - default
    if name == "joint_vel":
        return rng.uniform(-_JOINT_VEL, _JOINT_VEL, (b, dim))
    if name == "gait_clock":
        a = rng.uniform(0, 2 * np.pi, (b, 1))
        return np.concatenate([np.sin(a), np.cos(a)], axis=1)
    return rng.uniform(-_ACTION, _ACTION, (b, dim))  # last_action


def random_batches(contract: PolicyContract, n_batches: int, seed: int = 0,
                   limits: dict[str, JointLimits] | None = None, batch: int = BATCH) -> list[Batch]:
    """Scaled, clipped observations; the first batch has one sample (the deployed shape)."""
    rng = np.random.default_rng(seed)
    scale = np.concatenate([t.scale_vector() for t in contract.obs_terms])
    out = []
    for i in range(n_batches):
        b = 1 if i == 0 else batch
        steps = [np.concatenate([_term_values(t.name, t.dim, b, rng, contract, limits) for t in contract.obs_terms], axis=1)
                 * scale for _ in range(contract.history_length)]
        hist = np.clip(np.concatenate(steps, axis=1), -contract.obs_clip, contract.obs_clip)
        feed = {"obs_history": hist.astype(np.float32)}
        if contract.heights is not None:
            g = contract.heights
            feed["heights"] = (rng.uniform(-g.clip, g.clip, (b, g.size)) * g.scale).astype(np.float32)
        out.append(feed)
    return out


def recorded_batches(path: str | Path, contract: PolicyContract, batch: int = BATCH) -> list[Batch]:
    """An .npz with `obs_history` [N, H*one_step] (and `heights` [N, n_heights] for a perceptive policy)."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
        arrays = {k: data[k] for k in data.files}
    except Exception as e:
        raise ParityError(f"{path}: not a readable .npz of arrays ({type(e).__name__}: {str(e)[:120]})") from None
    sizes = {"obs_history": contract.obs_history_dim, "heights": contract.n_heights}
    feeds = {}
    for name in contract.input_names:
        if name not in arrays:
            raise ParityError(f"{path}: missing array '{name}' (has: {', '.join(arrays) or 'none'})")
        a = np.asarray(arrays[name])
        a = a.reshape(1, -1) if a.ndim == 1 else a
        if a.ndim != 2 or a.shape[1] != sizes[name] or not np.issubdtype(a.dtype, np.floating):
            raise ParityError(f"{path}: array '{name}' has shape {a.shape} {a.dtype}, "
                              f"expected float (N, {sizes[name]})")
        feeds[name] = a.astype(np.float32)
    n = {len(a) for a in feeds.values()}
    if len(n) != 1:
        raise ParityError(f"{path}: arrays {', '.join(feeds)} have different lengths {sorted(n)}")
    total = n.pop()
    return [{k: v[i:i + batch] for k, v in feeds.items()} for i in range(0, total, batch)]


def random_sequence(contract: PolicyContract, steps: int, seed: int = 0,
                    limits: dict[str, JointLimits] | None = None) -> np.ndarray:
    """[steps, obs] observations for a recurrent policy, one step at a time."""
    return np.concatenate([b["obs_history"] for b in random_batches(contract, steps, seed, limits, batch=1)])


def recorded_sequence(path: str | Path, contract: PolicyContract) -> np.ndarray:
    """A recording's observations in order: an .npz's `obs_history`, or the `/observation`
    topic of a `pimd --record` MCAP file (a policy with a history of 1 observes exactly that)."""
    path = Path(path)
    if path.suffix != ".mcap":
        return np.concatenate([b["obs_history"] for b in recorded_batches(path, contract)])
    if contract.history_length != 1:
        raise ParityError(f"{path}: an MCAP recording holds one step a tick; this policy observes a history of "
                          f"{contract.history_length}: give an .npz of obs_history")
    import json

    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            rows = [json.loads(m.data)["obs"] for _, _, m in make_reader(f).iter_messages(topics=["/observation"])]
    except Exception as e:
        raise ParityError(f"{path}: not a readable pimd recording ({type(e).__name__}: {str(e)[:120]})") from None
    seq = np.asarray(rows, dtype=np.float32).reshape(len(rows), -1)
    if len(rows) == 0 or seq.shape[1] != contract.obs_history_dim:
        raise ParityError(f"{path}: /observation has {len(rows)} steps of {seq.shape[1] if rows else 0} values, "
                          f"this policy observes {contract.obs_history_dim}")
    return seq


def run_sequence_parity(reference: torch.jit.ScriptModule, contract: PolicyContract, onnx_path: Path, pt_path: Path,
                        sequences: dict[str, np.ndarray], tolerance: float = TOLERANCE) -> dict[str, Any]:
    """A recurrent policy: each sequence stepped through from zero state by the reference module
    (which keeps its state), the TorchScript artifact (the same) and the ONNX session (its state
    carried from outputs to inputs by this caller, as the daemon's runtime does)."""
    import onnxruntime as ort

    scripted, ts_text = _load_script(pt_path)
    session = ort.InferenceSession(str(onnx_path), _one_thread(ort), providers=["CPUExecutionProvider"])
    report = _contract_report(contract, session, ts_text, tolerance)
    rec = contract.recurrent
    worst, scaled = {"torchscript": 0.0, "onnx": 0.0}, 0.0
    for name, seq in sequences.items():
        diff = {"torchscript": 0.0, "onnx": 0.0}
        reference.reset_memory()
        scripted.reset_memory()
        feed = {n: np.zeros((rec.layers, 1, rec.size), dtype=np.float32) for n in contract.state_inputs}
        for obs in seq:
            feed["obs_history"] = obs.reshape(1, -1).astype(np.float32)
            x = torch.from_numpy(feed["obs_history"])
            with torch.no_grad():
                eager, ts = reference(x).numpy(), scripted(x).numpy()
            out = session.run(list(contract.output_names), feed)
            feed.update(zip(contract.state_inputs, out[1:]))
            diff["torchscript"] = max(diff["torchscript"], _max_diff(eager, ts))
            diff["onnx"] = max(diff["onnx"], _max_diff(eager, out[0]))
            scaled = max(scaled, _scaled_diff(eager, ts), _scaled_diff(eager, out[0]))
        report["sources"][name] = {"batches": 1, "samples": len(seq), "max_abs_diff": diff}
        worst = {k: max(worst[k], diff[k]) for k in worst}
    return _finish_report(report, worst, scaled, tolerance)


def _one_thread(ort):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return opts


def _load_script(pt_path: Path) -> tuple[torch.jit.ScriptModule, str]:
    files = {TORCHSCRIPT_CONTRACT_FILE: ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.load(str(pt_path), map_location="cpu", _extra_files=files)
    text = files[TORCHSCRIPT_CONTRACT_FILE]
    return scripted, text.decode() if isinstance(text, bytes) else text


def _contract_report(contract: PolicyContract, session, ts_text: str | None, tolerance: float) -> dict[str, Any]:
    """`ts_text` None: there is no TorchScript artifact."""
    meta = session.get_modelmeta().custom_metadata_map
    want = contract.to_json()
    report = {"tolerance": tolerance, "contract_in_onnx": meta.get(ONNX_CONTRACT_KEY) == want}
    if ts_text is not None:
        report["contract_in_torchscript"] = ts_text == want
    return {**report, "sources": {}}


def _contracts_read_back(report: dict[str, Any]) -> bool:
    return all(v for k, v in report.items() if k.startswith("contract_in_"))


def _finish_report(report: dict[str, Any], worst: dict[str, float], scaled: float, tolerance: float) -> dict[str, Any]:
    """`scaled`: the worst |difference| / max(1, |reference action|), what the tolerance bounds (float32
    rounding grows with the value: a trained network's raw actions reach 50 on random inputs)."""
    report["max_abs_diff"] = worst
    report["max_scaled_diff"] = scaled
    report["passed"] = scaled <= tolerance and _contracts_read_back(report)
    return report


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return float("inf")
    d = np.abs(a.astype(np.float64) - b.astype(np.float64))
    return float(np.nan_to_num(d, nan=np.inf).max(initial=0.0))


def _scaled_diff(reference: np.ndarray, b: np.ndarray) -> float:
    if reference.shape != b.shape:
        return float("inf")
    a = reference.astype(np.float64)
    d = np.abs(a - b.astype(np.float64)) / np.maximum(1.0, np.abs(a))
    return float(np.nan_to_num(d, nan=np.inf).max(initial=0.0))


def run_parity(reference: nn.Module, contract: PolicyContract, onnx_path: Path, pt_path: Path,
               sources: dict[str, list[Batch]], tolerance: float = TOLERANCE) -> dict[str, Any]:
    """Max |difference| per backend and per batch source; `passed` when every difference is within
    tolerance x max(1, |action|) and both artifacts carry exactly this contract."""
    import onnxruntime as ort

    scripted, ts_text = _load_script(pt_path)
    session = ort.InferenceSession(str(onnx_path), _one_thread(ort), providers=["CPUExecutionProvider"])
    report = _contract_report(contract, session, ts_text, tolerance)
    worst, scaled = {"torchscript": 0.0, "onnx": 0.0}, 0.0
    reference.eval()
    for name, batches in sources.items():
        diff = {"torchscript": 0.0, "onnx": 0.0}
        for feed in batches:
            args = [torch.from_numpy(feed[n]) for n in contract.input_names]
            with torch.no_grad():
                eager = reference(*args).numpy()
                ts = scripted(*args).numpy()
            onnx_out = session.run(list(contract.output_names[:1]), feed)[0]
            diff["torchscript"] = max(diff["torchscript"], _max_diff(eager, ts))
            diff["onnx"] = max(diff["onnx"], _max_diff(eager, onnx_out))
            scaled = max(scaled, _scaled_diff(eager, ts), _scaled_diff(eager, onnx_out))
        report["sources"][name] = {"batches": len(batches), "samples": int(sum(len(f["obs_history"]) for f in batches)),
                                   "max_abs_diff": diff}
        worst = {k: max(worst[k], diff[k]) for k in worst}
    return _finish_report(report, worst, scaled, tolerance)


def format_report(report: dict[str, Any], title: str) -> str:
    lines = [f"parity {title}:"]
    for name, s in report["sources"].items():
        lines.append(f"  {name:<9} {s['batches']:>3} batches {s['samples']:>5} samples   max |diff| vs "
                     f"{report.get('reference', 'eager')}: {_diffs(s['max_abs_diff'])}")
    if not _contracts_read_back(report):
        lines.append("  the contract read back from an artifact differs from the one written")
    lines.append(f"  worst: {_diffs(report['max_abs_diff'])}; relative to max(1, |action|) "
                 f"{report['max_scaled_diff']:.3g} (tolerance {report['tolerance']:g}): "
                 f"{'PASS' if report['passed'] else 'FAIL'}")
    return "\n".join(lines)


def _diffs(d: dict[str, float]) -> str:
    return ", ".join(f"{backend} {v:.3g}" for backend, v in d.items())


def run_onnx_parity(original: Path, original_io: tuple[str, str], contract: PolicyContract, onnx_path: Path,
                    sources: dict[str, list[Batch]], tolerance: float = TOLERANCE) -> dict[str, Any]:
    """An artifact that is another trainer's ONNX graph under pimd's names (mjlab's): the original
    file's session, fed under its own input name, against the artifact's, batch by batch."""
    import onnxruntime as ort

    reference = ort.InferenceSession(str(original), _one_thread(ort), providers=["CPUExecutionProvider"])
    session = ort.InferenceSession(str(onnx_path), _one_thread(ort), providers=["CPUExecutionProvider"])
    report = {**_contract_report(contract, session, None, tolerance), "reference": original.name}
    name_in, name_out = original_io
    worst, scaled = {"onnx": 0.0}, 0.0
    for name, batches in sources.items():
        diff = 0.0
        for feed in batches:
            want = reference.run([name_out], {name_in: feed["obs_history"]})[0]
            got = session.run(list(contract.output_names[:1]), feed)[0]
            diff, scaled = max(diff, _max_diff(want, got)), max(scaled, _scaled_diff(want, got))
        report["sources"][name] = {"batches": len(batches), "samples": int(sum(len(f["obs_history"]) for f in batches)),
                                   "max_abs_diff": {"onnx": diff}}
        worst["onnx"] = max(worst["onnx"], diff)
    return _finish_report(report, worst, scaled, tolerance)
