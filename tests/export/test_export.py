import json

import numpy as np
import onnx
import pytest
import torch
import yaml

from pimd.contract import ONNX_CONTRACT_KEY, PolicyContract
from pimd.export import pipeline
from pimd.export.artifact import write_artifacts
from pimd.export.cli import main
from pimd.export.networks import deployable
from pimd.export.parity import random_batches, run_parity
from pimd.runtime import load_policy
from pimd.typed_config import to_dict

ACTIONS = {"h1": 19, "gr1": 23}
ONE_STEP = {"h1": 66, "gr1": 78}


def check_artifacts(stem, contract: PolicyContract, model, kit) -> None:
    """Both artifacts load in the daemon's runtime, carry the contract and act like the eager network."""
    report = json.loads(stem.with_suffix(".parity.json").read_text())
    assert report["passed"] and report["max_abs_diff"]["onnx"] <= 1e-5
    obs, heights = kit.observation(contract)
    want = kit.eager_actions(model, obs, heights)
    for suffix in (".onnx", ".pt"):
        policy = load_policy(stem.with_suffix(suffix))
        assert policy.contract == contract
        got = policy.act(obs, heights)
        assert got.shape == (contract.n_actions,) and got.dtype == np.float32
        np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("order", ["newest_first", "newest_last"])
@pytest.mark.parametrize("kind", ["him", "pim"])
@pytest.mark.parametrize("robot", ["h1", "gr1"])
def test_pimd_checkpoint_exports_for_each_robot_kind_and_history_order(kit, robot, kind, order):
    contract = kit.contract(robot, kind, order)
    assert contract.one_step_dim == ONE_STEP[robot]
    model = kit.model(contract)
    ckpt = kit.pimd_checkpoint("ckpt.pt", model, contract)
    assert main([str(ckpt), "-o", str(kit.tmp / "out"), "--check", "3"]) == 0
    stem = kit.tmp / "out"
    check_artifacts(stem, contract, model, kit)
    m = onnx.load(str(stem.with_suffix(".onnx")))
    ins = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in m.graph.input}
    want_ins = {"obs_history": ["batch", 6 * ONE_STEP[robot]]} | ({"heights": ["batch", 96]} if kind == "pim" else {})
    assert ins == want_ins
    assert [o.name for o in m.graph.output] == ["actions"]
    assert max(o.version for o in m.opset_import if o.domain in ("", "ai.onnx")) >= 17


def test_himloco_runner_checkpoint_with_robot_defaults(kit, capsys):
    contract = kit.contract("h1", "pim")
    model = kit.model(contract, seed=3)
    ckpt = kit.himloco_checkpoint("model_1500.pt", model)
    assert main([str(ckpt), "--robot", "h1", "--check", "2"]) == 0  # default OUT: beside the input
    check_artifacts(kit.tmp / "model_1500_policy", contract, model, kit)
    # nothing in the checkpoint says how it was trained: the user is told whose figures it now carries
    assert "note: model_1500.pt carries no contract: its default pose, gains, action and observation scales, " \
           "history and height grid are the h1 robot config's" in capsys.readouterr().out


def _facts_state_dict(one_step: int, n: int, heights: int = 0, history: int = 6, critic_obs: int = 238):
    """Key names and shapes written out from the facts file, not from pimd's classes."""
    g = torch.Generator().manual_seed(5)
    shapes = {"std": (n,)}
    layers = {
        "estimator.encoder": [(128, history * one_step + heights), (64, 128), (19, 64)],
        "estimator.target": [(128, one_step), (64, 128), (16, 64)],
        "actor": [(512, one_step + heights + 3 + 16), (256, 512), (128, 256), (n, 128)],
        "critic": [(512, critic_obs), (256, 512), (128, 256), (1, 128)],
    }
    for prefix, ws in layers.items():
        for i, (o, k) in enumerate(ws):
            shapes[f"{prefix}.{2 * i}.weight"], shapes[f"{prefix}.{2 * i}.bias"] = (o, k), (o,)
    shapes["estimator.proto.weight"] = (32, 16)
    return {k: torch.randn(s, generator=g) / 8 for k, s in shapes.items()}


@pytest.mark.parametrize("robot,heights", [("h1", 0), ("gr1", 0), ("h1", 96), ("gr1", 96)])
def test_facts_file_himloco_checkpoint(kit, robot, heights):
    state = _facts_state_dict(ONE_STEP[robot], ACTIONS[robot], heights)
    params = [torch.nn.Parameter(v.clone()) for v in state.values()]
    opt = torch.optim.Adam(params, lr=1e-3)
    sum(p.sum() for p in params).backward()
    opt.step()
    ckpt = kit.save("himloco.pt", {"model_state_dict": state, "optimizer_state_dict": opt.state_dict(),
                                   "estimator_optimizer_state_dict": opt.state_dict(), "iter": 42, "infos": None})
    out = kit.tmp / "p"
    assert main([str(ckpt), "--robot", robot, "-o", str(out), "--check", "2"]) == 0
    policy = load_policy(out.with_suffix(".onnx"))
    assert policy.contract.kind == ("pim" if heights else "him")
    # the HIMLoco computation by hand: actor(cat(o_t [, heights], v, z / |z|)), newest step first
    obs, h = kit.observation(policy.contract)
    x = torch.from_numpy(obs)[None]
    hh = None if h is None else torch.from_numpy(h)[None]
    act = lambda p, v: torch.nn.functional.linear(v, state[p + ".weight"], state[p + ".bias"])  # noqa: E731
    e = torch.cat([x, hh], 1) if hh is not None else x
    e = act("estimator.encoder.4", torch.nn.functional.elu(act("estimator.encoder.2", torch.nn.functional.elu(act("estimator.encoder.0", e)))))
    z = e[:, 3:] / e[:, 3:].norm(dim=1, keepdim=True)
    a = torch.cat([x[:, :ONE_STEP[robot]]] + ([hh] if hh is not None else []) + [e[:, :3], z], 1)
    for i in (0, 2, 4):
        a = torch.nn.functional.elu(act(f"actor.{i}", a))
    want = act("actor.6", a)[0].numpy()
    for suffix in (".onnx", ".pt"):
        np.testing.assert_allclose(load_policy(out.with_suffix(suffix)).act(obs, h), want, atol=1e-5, rtol=0)


def test_contract_yaml_over_robot_defaults_and_alone(kit):
    contract = kit.contract("gr1", "him", "newest_last")
    model = kit.model(contract, seed=4)
    ckpt = kit.himloco_checkpoint("c.pt", model)
    partial = kit.tmp / "partial.yaml"
    partial.write_text("history_order: newest_last\n")
    assert main([str(ckpt), "--robot", "gr1", "--contract", str(partial), "-o", str(kit.tmp / "a"), "--check", "2"]) == 0
    check_artifacts(kit.tmp / "a", contract, model, kit)
    full = kit.tmp / "full.yaml"
    full.write_text(yaml.safe_dump(to_dict(contract)))
    assert main([str(ckpt), "--contract", str(full), "-o", str(kit.tmp / "b"), "--check", "2"]) == 0
    check_artifacts(kit.tmp / "b", contract, model, kit)



def test_himloco_height_sign_via_contract_yaml(kit):
    """A perceptive policy trained on legged_gym's clip(base_z - 0.5 - h, -1, 1) * 5 (base minus
    terrain) is exported with offset -0.5, scale -5; the daemon then feeds it that convention."""
    contract = kit.contract("h1", "pim")
    ckpt = kit.himloco_checkpoint("p.pt", kit.model(contract, seed=5))
    over = kit.tmp / "heights.yaml"
    over.write_text("heights: {offset: -0.5, scale: -5.0}\n")
    assert main([str(ckpt), "--robot", "h1", "--contract", str(over), "-o", str(kit.tmp / "h"), "--check", "2"]) == 0
    g = load_policy(kit.tmp / "h.onnx").contract.heights
    assert (g.offset, g.scale, g.clip) == (-0.5, -5.0, 1.0)
    # flat ground 1 m under the base: legged_gym's clip(1.0 - 0.5, -1, 1) * 5 = 2.5
    assert g.encode(np.zeros(g.size), 1.0).tolist() == [2.5] * g.size

def test_torchscript_module_is_reexported_with_metadata(kit):
    contract = kit.contract("h1", "him")
    model = kit.model(contract, seed=6)
    scripted = torch.jit.script(deployable(model))  # what HIMLoco's exporter writes: forward(obs_history)
    src = kit.tmp / "policy_1.pt"
    scripted.save(str(src))
    assert main([str(src), "--robot", "h1", "-o", str(kit.tmp / "re"), "--check", "2"]) == 0
    check_artifacts(kit.tmp / "re", contract, model, kit)
    # a pimd artifact re-exports from its own contract
    assert main([str(kit.tmp / "re.pt"), "-o", str(kit.tmp / "again"), "--check", "2"]) == 0
    check_artifacts(kit.tmp / "again", contract, model, kit)


def test_recorded_batches_are_compared_too(kit, capsys):
    contract = kit.contract("h1", "pim")
    model = kit.model(contract)
    ckpt = kit.pimd_checkpoint("c.pt", model, contract)
    rec = kit.tmp / "rec.npz"
    b = random_batches(contract, 3, seed=9, batch=10)
    np.savez(rec, obs_history=np.concatenate([x["obs_history"] for x in b]),
             heights=np.concatenate([x["heights"] for x in b]))
    assert main([str(ckpt), "-o", str(kit.tmp / "o"), "--check", "2", "--recorded", str(rec)]) == 0
    report = json.loads((kit.tmp / "o.parity.json").read_text())
    assert report["sources"]["recorded"]["samples"] == 21
    assert "recorded" in capsys.readouterr().out


def test_write_artifacts_metadata_and_dynamic_batch(kit):
    import onnxruntime as ort

    contract = kit.contract("gr1", "pim")
    model = kit.model(contract)
    onnx_path, pt_path = write_artifacts(deployable(model), contract, kit.tmp / "w.onnx")
    assert (onnx_path.name, pt_path.name) == ("w.onnx", "w.pt")
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert PolicyContract.from_json(meta[ONNX_CONTRACT_KEY], "x") == contract
    assert meta["joint_names"].split(",") == list(contract.joint_names)
    assert [float(v) for v in meta["joint_stiffness"].split(",")] == list(contract.kp)
    assert [float(v) for v in meta["joint_damping"].split(",")] == list(contract.kd)
    assert [float(v) for v in meta["default_joint_pos"].split(",")] == list(contract.default_joint_pos)
    assert [float(v) for v in meta["action_scale"].split(",")] == list(contract.action_scale)
    assert meta["observation_names"].split(",") == contract.observation_names()
    feed = random_batches(contract, 2, batch=5)[1]
    out = ort.InferenceSession(str(onnx_path)).run(None, feed)[0]
    assert out.shape == (5, 23) and out.dtype == np.float32


def test_parity_failure_is_reported_and_removes_the_artifacts(kit, monkeypatch, capsys):
    contract = kit.contract("h1", "him")
    model = kit.model(contract)
    onnx_path, pt_path = write_artifacts(deployable(model), contract, kit.tmp / "x")
    other = deployable(kit.model(contract, seed=11))
    report = run_parity(other, contract, onnx_path, pt_path, {"random": random_batches(contract, 2)})
    assert not report["passed"] and report["max_abs_diff"]["onnx"] > 1e-3

    real = pipeline.run_parity
    monkeypatch.setattr(pipeline, "run_parity", lambda *a, **k: real(*a, tolerance=-1.0))
    ckpt = kit.pimd_checkpoint("c.pt", model, contract)
    assert main([str(ckpt), "-o", str(kit.tmp / "f"), "--check", "2"]) == 2
    err = capsys.readouterr().err.strip()
    assert "parity failed: max |diff| torchscript" in err and len(err.splitlines()) == 1
    assert not (kit.tmp / "f.onnx").exists() and not (kit.tmp / "f.pt").exists()
    assert json.loads((kit.tmp / "f.parity.json").read_text())["passed"] is False


def test_inspect_prints_format_dims_and_contract(kit, capsys):
    contract = kit.contract("gr1", "pim")
    model = kit.model(contract)
    ckpt = kit.himloco_checkpoint("h.pt", model)
    assert main(["--inspect", str(ckpt)]) == 0
    out = capsys.readouterr().out
    assert "himloco-runner" in out and "one_step: 78" in out and "n_heights: 96" in out and "history_length: 6" in out
    assert "contract: none" in out
    pimd = kit.pimd_checkpoint("p.pt", model, contract)
    assert main([str(pimd), "-o", str(kit.tmp / "a"), "--check", "1"]) == 0
    capsys.readouterr()
    for path in (pimd, kit.tmp / "a.onnx", kit.tmp / "a.pt"):
        assert main(["--inspect", str(path)]) == 0
        out = capsys.readouterr().out
        assert "robot: gr1" in out and "kind: pim" in out
    assert main(["--inspect", str(kit.tmp / "a.onnx")]) == 0
    assert "input  heights ['batch', 96]" in capsys.readouterr().out


def test_the_tolerance_grows_with_the_action_above_1():
    """float32 rounding grows with the value: a trained network's raw actions reach 50 on random inputs,
    and 1.7e-5 of difference there is 3e-7 of it; below 1 the bound is absolute."""
    from pimd.export.parity import TOLERANCE, _scaled_diff

    big, small = np.array([[50.0, -0.2]]), np.array([[0.5, -0.2]])
    assert _scaled_diff(big, big + [[2e-5, 0.0]]) < TOLERANCE < _scaled_diff(small, small + [[2e-5, 0.0]])
    assert _scaled_diff(big, big + [[0.0, 2e-5]]) > TOLERANCE  # the small action beside it: absolute
