"""mjlab's ONNX policies: `pimd-export --from mjlab policy.onnx --robot NAME`.

mjlab's exporter writes the actor (its observation normaliser inside) with metadata that says how
it was trained (docs/mjlab.md). That metadata becomes a policy description, and so pimd's contract
against the robot config, by joint name. The artifact is mjlab's graph itself, its input and output
renamed to the contract's, carrying both metadata: only OUT.onnx (pimd makes no TorchScript module
from an ONNX graph)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import onnx

from pimd.contract import ONNX_CONTRACT_KEY, TERM_DIMS, PolicyContract
from pimd.errors import ContractError
from pimd.export.describe import load_onnx
from pimd.export.artifact import artifact_paths, onnx_metadata
from pimd.export.description import ActionSpec, ObservationSpec, PolicyDescription, TermSpec
from pimd.export.parity import BATCH, ParityError, format_report, random_batches, recorded_batches, run_onnx_parity
from pimd.robot_config import RobotConfig, load_robot_config

# mjlab's observation term -> the pimd term with the same meaning
TERMS = {"base_ang_vel": "base_ang_vel", "projected_gravity": "projected_gravity", "joint_pos": "joint_pos",
         "joint_vel": "joint_vel", "actions": "last_action", "command": "commands"}
# mjlab terms pimd cannot supply on the robot: refused, never fed zeros
UNSUPPLIED = {
    "base_lin_vel": "pimd has no linear velocity estimate on the robot (mjlab's deployable velocity tasks drop it)",
    "height_scan": "pimd's height grid is its own input and encoding, not mjlab's ray distances in the observation",
}
REQUIRED_KEYS = ("joint_names", "joint_stiffness", "joint_damping", "default_joint_pos", "action_scale",
                 "command_names", "observation_names", "observation_terms_scale", "observation_terms_clip",
                 "observation_terms_history_length", "observation_terms_flatten_history_dim")
POLICY_DT = 0.02  # not in the metadata: mjlab's velocity task steps 0.005 s x decimation 4
VELOCITY_COMMAND = "twist"  # mjlab's (vx, vy, wz) command, pimd's commands term


@dataclass
class MjlabExport:
    onnx_path: Path
    report_path: Path
    report: dict[str, Any]
    contract: PolicyContract


@dataclass(frozen=True)
class MjlabFile:
    model: onnx.ModelProto
    meta: dict[str, str]
    input_name: str
    input_size: int | None  # None: not a fixed size
    output_name: str
    output_size: int | None


def read_mjlab_onnx(path: Path) -> MjlabFile:
    if not path.is_file():
        raise ContractError(f"{path}: {'is a folder, not' if path.is_dir() else 'not found:'} an mjlab policy (.onnx)")
    model = load_onnx(path)
    g = model.graph
    inits = {i.name for i in g.initializer}
    inputs = [i for i in g.input if i.name not in inits]
    if len(inputs) != 1 or len(g.output) != 1:
        raise ContractError(f"{path}: the graph has inputs {[i.name for i in inputs]} and outputs "
                            f"{[o.name for o in g.output]}; an mjlab actor has one of each (obs -> actions; a "
                            "recurrent mjlab actor is not imported)")
    return MjlabFile(model, {p.key: p.value for p in model.metadata_props}, inputs[0].name, _last_dim(inputs[0]),
                     g.output[0].name, _last_dim(g.output[0]))


def _last_dim(v: onnx.ValueInfoProto) -> int | None:
    dims = v.type.tensor_type.shape.dim
    return dims[-1].dim_value if dims and dims[-1].HasField("dim_value") else None


class _Meta:
    """mjlab's encoding: comma lists, numbers to 3 decimals, a nested list joined by ';',
    booleans and ints as floats (1.000), a non-list as str(v)."""

    def __init__(self, meta: dict[str, str], where: str):
        self.meta, self.where = meta, where
        missing = [k for k in REQUIRED_KEYS if k not in meta]
        if missing:
            raise ContractError(f"{where}: no mjlab metadata '{missing[0]}' (keys: {', '.join(meta) or 'none'}); "
                                "mjlab 1.6 writes it")

    def strings(self, key: str) -> list[str]:
        text = self.meta[key].strip()
        return [s.strip() for s in text.split(",")] if text else []

    def _number(self, key: str, i: int, text: str) -> float:
        try:
            return float(text)
        except ValueError:
            raise ContractError(f"{self.where}: metadata '{key}' entry {i} '{text}' is not a number") from None

    def numbers(self, key: str) -> list[float]:
        return [self._number(key, i, s) for i, s in enumerate(self.strings(key))]

    def per_term(self, key: str, terms: list[str]) -> list[tuple[float, ...]]:
        """One entry per term, each a number or a ';' list of them."""
        v = self.strings(key)
        if len(v) != len(terms):
            raise ContractError(f"{self.where}: metadata '{key}' has {len(v)} entries for {len(terms)} "
                                f"observation_names")
        return [tuple(self._number(key, i, x) for x in s.split(";")) for i, s in enumerate(v)]

    def per_joint(self, key: str, n: int) -> list[float]:
        v = self.numbers(key)
        if len(v) != n:
            raise ContractError(f"{self.where}: metadata '{key}' has {len(v)} values for {n} joint_names")
        return v


def mjlab_description(meta: dict[str, str], where: str) -> PolicyDescription:
    """The policy description mjlab's metadata says: joints in its (the network's) order, clip then
    scale per term as one whole-step scale and obs_clip, one observation step (no history)."""
    m = _Meta(meta, where)
    joints = m.strings("joint_names")
    if not joints or len(set(joints)) != len(joints):
        raise ContractError(f"{where}: metadata 'joint_names' {meta['joint_names']!r} is not a list of distinct names")
    n = len(joints)
    names = m.strings("observation_names")
    for t in names:
        if t in UNSUPPLIED:
            raise ContractError(f"{where}: observation term '{t}': {UNSUPPLIED[t]}")
        if t not in TERMS:
            raise ContractError(f"{where}: observation term '{t}' is not one pimd supplies "
                                f"(it supplies mjlab's {', '.join(TERMS)})")
    if len(set(names)) != len(names) or not names:
        raise ContractError(f"{where}: metadata 'observation_names' {meta['observation_names']!r} names no term, "
                            "or one twice")
    if "command" in names and VELOCITY_COMMAND not in m.strings("command_names"):
        raise ContractError(f"{where}: observation term 'command' with command_names {meta['command_names']!r}: pimd "
                            f"supplies the velocity command (vx, vy, wz), mjlab's '{VELOCITY_COMMAND}'")
    _check_history(m, names)
    terms = []
    for t, s in zip(names, m.per_term("observation_terms_scale", names)):
        dim = TERM_DIMS[TERMS[t]](n)
        if len(s) not in (1, dim):
            raise ContractError(f"{where}: metadata 'observation_terms_scale' of term '{t}' has {len(s)} values "
                                f"for a term of {dim}")
        terms.append(TermSpec(TERMS[t], s))
    action_scale = m.numbers("action_scale")
    if len(action_scale) not in (1, n):
        raise ContractError(f"{where}: metadata 'action_scale' has {len(action_scale)} values for {n} joint_names")
    desc = PolicyDescription(
        joints=tuple(joints), default_pose=tuple(m.per_joint("default_joint_pos", n)),
        kp=tuple(m.per_joint("joint_stiffness", n)), kd=tuple(m.per_joint("joint_damping", n)),
        observation=ObservationSpec(terms=tuple(terms), clip=_obs_clip(m, names, terms), history=1),
        action=ActionSpec(scale=tuple(action_scale)), dt=POLICY_DT)
    desc.validate(where, "")
    return desc


def _check_history(m: _Meta, names: list[str]) -> None:
    """History 0 (none) or 1 is one step. mjlab stacks each term's own frames, oldest first, in the
    term's place; pimd's history is of whole steps: no layout pimd builds."""
    for key, ok, what in (("observation_terms_history_length", lambda h: 0 <= h < math.inf and h == int(h),
                           "a count of steps"),
                          ("observation_terms_flatten_history_dim", lambda b: b in (0.0, 1.0), "a boolean (0 or 1)")):
        for i, v in enumerate(m.per_term(key, names)):
            if len(v) != 1 or not ok(v[0]):
                raise ContractError(f"{m.where}: metadata '{key}' entry {i} '{m.strings(key)[i]}' is not {what}")
    hist = [v[0] for v in m.per_term("observation_terms_history_length", names)]
    stacked = [f"{t} ({int(h)})" for t, h in zip(names, hist) if h > 1]
    if stacked:
        raise ContractError(f"{m.where}: observation_terms_history_length: {', '.join(stacked)}: mjlab stacks each "
                            "term's frames oldest first in its place; pimd's history is of whole steps, newest "
                            "first: export the policy without history")


def _obs_clip(m: _Meta, names: list[str], terms: list[TermSpec]) -> float:
    """mjlab clips each term to its [min, max], then scales; pimd scales every value, then clips it
    to one +-obs_clip. Equal where every term's clip is symmetric and clip x |scale| is the same
    bound for every value (or no term is clipped): refused otherwise."""
    clips = m.per_term("observation_terms_clip", names)
    bounds = set()
    for t, c, spec in zip(names, clips, terms):
        if len(c) != 2 or not c[0] <= c[1]:
            raise ContractError(f"{m.where}: metadata 'observation_terms_clip' of term '{t}' is "
                                f"{';'.join(f'{x:g}' for x in c)}, not min;max")
        if c == (-math.inf, math.inf):
            bounds.add(math.inf)
        elif c[0] != -c[1]:
            raise ContractError(f"{m.where}: observation_terms_clip: term '{t}' clips to [{c[0]:g}, {c[1]:g}]: pimd "
                                "clips every observation to one symmetric bound (obs_clip), it cannot express this")
        else:
            bounds.update(round(c[1] * abs(s), 9) for s in spec.scale)
    if len(bounds) > 1:
        per = ", ".join(f"{t} [{c[0]:g}, {c[1]:g}]" for t, c in zip(names, clips))
        raise ContractError(f"{m.where}: observation_terms_clip per term ({per}) with these scales is not one bound "
                            "on every scaled value: pimd's contract has one obs_clip, it cannot express this")
    return bounds.pop()


def rename_io(model: onnx.ModelProto, renames: dict[str, str], where: str) -> None:
    """Give the graph's input and output the contract's names, everywhere they are used."""
    g = model.graph
    used = {v for node in g.node for v in (*node.input, *node.output)} | {i.name for i in g.initializer}
    for old, new in renames.items():
        if old != new and new in used:
            raise ContractError(f"{where}: the graph already has a value named '{new}': cannot rename '{old}' to it")
    for node in g.node:
        node.input[:] = [renames.get(v, v) for v in node.input]
        node.output[:] = [renames.get(v, v) for v in node.output]
    for v in (*g.input, *g.output, *g.value_info):
        v.name = renames.get(v.name, v.name)


def export_mjlab(path: str | Path, out_stem: str | Path, *, robot: str, checks: int, seed: int = 0,
                 recorded: str | Path | None = None) -> MjlabExport:
    """mjlab's policy.onnx -> OUT.onnx (its graph, pimd's names and contract, mjlab's metadata kept)
    and OUT.parity.json: the original file against OUT.onnx in ONNX Runtime on batch-1 feeds
    (mjlab's graphs take a batch of 1), checks x BATCH random ones and the recorded ones."""
    path, out = Path(path), Path(out_stem)
    cfg = load_robot_config(robot)
    src = read_mjlab_onnx(path)
    onnx_path = artifact_paths(out)[0]
    if path.resolve() == onnx_path.resolve():
        raise ContractError(f"{path}: the output {onnx_path} would overwrite the input; choose another -o")
    contract = mjlab_contract(src, cfg, str(path))
    sources = {"random": random_batches(contract, checks * BATCH, seed, cfg.limits, batch=1)}
    if recorded is not None:
        sources["recorded"] = recorded_batches(recorded, contract, batch=1)
    model = src.model
    rename_io(model, {src.input_name: contract.input_names[0], src.output_name: contract.output_names[0]}, str(path))
    mjlab_meta = {k: v for k, v in src.meta.items() if k != ONNX_CONTRACT_KEY}
    # mjlab's keys as mjlab wrote them (a consumer of mjlab files reads this one too); the contract is pimd's
    onnx.helper.set_model_props(model, {**onnx_metadata(contract), **mjlab_meta, ONNX_CONTRACT_KEY: contract.to_json()})
    onnx.checker.check_model(model)
    onnx_path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(onnx_path))
    report = run_onnx_parity(path, (src.input_name, src.output_name), contract, onnx_path, sources)
    report["artifacts"] = {"onnx": str(onnx_path)}
    report_path = onnx_path.with_suffix(".parity.json")
    report_path.write_text(json.dumps(report, indent=2) + "\n")
    print(format_report(report, f"{path.name} (mjlab, {cfg.robot}) against {onnx_path.name}"))
    if not report["passed"]:
        onnx_path.unlink()
        raise ParityError(f"{out}: parity failed: max |diff| onnx {report['max_abs_diff']['onnx']:.3g}, "
                          f"{report['max_scaled_diff']:.3g} relative to max(1, |action|) > {report['tolerance']:g} "
                          f"(report {report_path}; artifact removed)")
    return MjlabExport(onnx_path, report_path, report, contract)


def mjlab_contract(src: MjlabFile, robot: RobotConfig, where: str) -> PolicyContract:
    """The contract on `robot`; the graph's sizes must be the metadata's."""
    desc = mjlab_description(src.meta, where)
    n = len(desc.joints)
    if src.input_size is not None and src.input_size != desc.one_step_dim:
        raise ContractError(f"{where}: input '{src.input_name}' takes {src.input_size} values; the metadata's terms "
                            f"({', '.join(src.meta['observation_names'].split(','))}) for {n} joints are "
                            f"{desc.one_step_dim}")
    if src.output_size is not None and src.output_size != n:
        raise ContractError(f"{where}: output '{src.output_name}' gives {src.output_size} actions for {n} joint_names")
    contract, notes = desc.contract(robot, where)
    for note in notes:
        print(f"note: {note}")
    print(f"note: {Path(where).name}: policy period {POLICY_DT} s (mjlab writes none; its velocity task's "
          "0.005 s x 4); the metadata's numbers have 3 decimals, as mjlab writes them")
    return contract
