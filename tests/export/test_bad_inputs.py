"""Every refusal: exit code 2 and one line on stderr naming the file, the key and the shapes."""
import dataclasses
import math
import os
import pickle

import pytest
import torch

from pimd.export.cli import main
from pimd.export.networks import deployable


def refuse(capsys, argv, *fragments) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    for f in fragments:
        assert f in err, err
    return err


class WouldRunCode:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_not_a_file_and_not_a_torch_file(kit, capsys):
    refuse(capsys, [kit.tmp / "missing.pt"], "missing.pt: not a file")
    text = kit.tmp / "notes.pt"
    text.write_text("hello, not a checkpoint\n")
    refuse(capsys, [text], "notes.pt: not a torch checkpoint")
    empty = kit.tmp / "empty.pt"
    empty.write_bytes(b"")
    refuse(capsys, [empty], "empty.pt: not a torch checkpoint")
    refuse(capsys, [kit.save("list.pt", [torch.zeros(2)])], "list.pt: holds a list, expected a dict with key 'model_state_dict'")
    model = kit.tmp / "policy.onnx"
    model.write_bytes(b"\x08\x07")
    refuse(capsys, [model, "--robot", "h1"], "policy.onnx: a .onnx file; pimd-export reads checkpoints")
    refuse(capsys, ["--inspect", model], "policy.onnx: not a loadable ONNX model")


@pytest.mark.parametrize("writer", ["torch.save", "pickle.dump"])
def test_a_pickle_that_needs_code_is_refused_and_never_run(kit, capsys, writer):
    marker = kit.tmp / "MARKER"
    payload = {"model_state_dict": {"std": torch.ones(19)}, "infos": WouldRunCode(marker)}
    path = kit.tmp / "evil.pt"
    if writer == "torch.save":
        torch.save(payload, path)
    else:
        with open(path, "wb") as f:
            pickle.dump(payload, f)
    refuse(capsys, [path, "--robot", "h1"], "evil.pt: refused: unpickling it would call code", "system")
    refuse(capsys, ["--inspect", path], "refused")
    assert not marker.exists()


def test_missing_keys(kit, capsys):
    contract = kit.contract("h1", "him")
    state = kit.model(contract).state_dict()
    refuse(capsys, [kit.save("a.pt", {"optimizer_state_dict": {}, "iter": 3}), "--robot", "h1"],
           "a.pt: missing key 'model_state_dict'")
    for key in ("actor.6.bias", "estimator.proto.weight", "std", "estimator.target.0.weight"):
        cut = {k: v for k, v in state.items() if k != key}
        refuse(capsys, [kit.save("b.pt", {"model_state_dict": cut}), "--robot", "h1"],
               "b.pt: key 'model_state_dict'", f"missing key '{key}'")


def test_layers_that_do_not_fit(kit, capsys):
    contract = kit.contract("h1", "pim")
    state = kit.model(contract).state_dict()
    # actor input of a PIM network with a 48-point height grid, checked against the 96-point contract
    small = kit.model(dataclasses.replace(contract, heights=dataclasses.replace(contract.heights, nx=6))).state_dict()
    refuse(capsys, [kit.save("h.pt", {"model_state_dict": small}), "--robot", "h1"],
           "h.pt: key 'model_state_dict': key 'actor.0.weight' has shape (512, 133)",
           "actor input 133 != one_step 66 + 3 + latent 16 + 96 heights = 181")
    bad = dict(state, **{"actor.2.weight": torch.zeros(256, 300)})
    refuse(capsys, [kit.save("c.pt", {"model_state_dict": bad}), "--robot", "h1"],
           "key 'actor.2.weight' has shape (256, 300): its input 300 does not fit the previous layer's output 512")
    bad = dict(state, **{"estimator.encoder.4.weight": torch.zeros(20, 64), "estimator.encoder.4.bias": torch.zeros(20)})
    refuse(capsys, [kit.save("d.pt", {"model_state_dict": bad}), "--robot", "h1"],
           "key 'estimator.encoder.4.weight' has 20 outputs: expected 3 + latent 16")
    bad = dict(state, std=torch.ones(12))
    refuse(capsys, [kit.save("e.pt", {"model_state_dict": bad}), "--robot", "h1"], "key 'std' has shape (12,)")


def test_contract_that_disagrees_with_the_checkpoint(kit, capsys):
    h1 = kit.contract("h1", "pim")
    model = kit.model(h1)
    ckpt = kit.himloco_checkpoint("h1.pt", model)
    refuse(capsys, [ckpt, "--robot", "gr1"], "h1.pt: key 'model_state_dict': key 'estimator.target.0.weight' has shape (128, 66)",
           "one_step 78")
    # embedded contract says history 5, the network holds 6
    short = dataclasses.replace(h1, history_length=5)
    refuse(capsys, [kit.pimd_checkpoint("p.pt", model, short)],
           "key 'estimator.encoder.0.weight' has shape (128, 492): estimator input 492 != history 5 x one_step 66 + 96 heights = 426")
    # a blind network against a perceptive contract file
    blind = kit.himloco_checkpoint("b.pt", kit.model(kit.contract("h1", "him")))
    yaml_file = kit.tmp / "pim.yaml"
    yaml_file.write_text("kind: pim\n")
    refuse(capsys, [blind, "--robot", "h1", "--contract", yaml_file],
           "key 'actor.0.weight' has shape (512, 85): actor input 85 != one_step 66 + 3 + latent 16 + 96 heights = 181")
    # an embedded contract and a --contract file that differ
    order = kit.tmp / "order.yaml"
    order.write_text("history_order: newest_last\n")
    refuse(capsys, [kit.pimd_checkpoint("q.pt", model, h1), "--robot", "h1", "--contract", order],
           "q.pt: the embedded contract and", "field 'history_order'")
    # a contract for another robot than --robot
    refuse(capsys, [kit.pimd_checkpoint("r.pt", model, h1), "--robot", "gr1"], "policy is for robot 'h1', config is 'gr1'")
    # no contract at all
    refuse(capsys, [ckpt], "h1.pt: carries no contract: give --robot")
    # a TorchScript module whose input does not fit the contract
    ts = kit.tmp / "ts.pt"
    torch.jit.script(deployable(model)).save(str(ts))
    refuse(capsys, [ts, "--robot", "h1", "--contract", kit.tmp / "him.yaml"], "him.yaml: contract file not found")
    refuse(capsys, [ts, "--robot", "h1"], "ts.pt: forward(obs_history [2, 396]) fails")


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_nan_or_inf_weights(kit, capsys, value):
    contract = kit.contract("gr1", "him")
    state = kit.model(contract).state_dict()
    state["actor.4.weight"][3, 7] = value
    refuse(capsys, [kit.save("n.pt", {"model_state_dict": state}), "--robot", "gr1"],
           "n.pt: key 'model_state_dict': key 'actor.4.weight' (128, 256) holds NaN or Inf (1 of 32768 values)")
    model = kit.model(contract)
    with torch.no_grad():
        model.actor[0].bias[0] = value
    ts = kit.tmp / "ts.pt"
    torch.jit.script(deployable(model)).save(str(ts))
    refuse(capsys, [ts, "--robot", "gr1"], "ts.pt: key 'actor.0.bias' (512,) holds NaN or Inf")


def test_unknown_robot_and_bad_options(kit, capsys):
    ckpt = kit.himloco_checkpoint("h.pt", kit.model(kit.contract("h1", "him")))
    refuse(capsys, [ckpt, "--robot", "g1"], "unknown robot 'g1'")
    refuse(capsys, ["--stand", "--robot", "atlas", "-o", kit.tmp / "s"], "unknown robot 'atlas'")
    refuse(capsys, [ckpt, "--robot", "h1", "-o", kit.tmp / "h"], "would overwrite the input")
    refuse(capsys, [ckpt, "--robot", "h1", "--check", "0"], "--check 0")
    bad_yaml = kit.tmp / "bad.yaml"
    bad_yaml.write_text("history_length: [\n")
    refuse(capsys, [ckpt, "--robot", "h1", "--contract", bad_yaml], "bad.yaml: not valid YAML")
    unknown = kit.tmp / "unknown.yaml"
    unknown.write_text("histroy_length: 5\n")
    refuse(capsys, [ckpt, "--robot", "h1", "--contract", unknown], "unknown.yaml: field 'histroy_length': unknown key")
    refuse(capsys, [ckpt, "--robot", "h1", "--recorded", kit.tmp / "nothing.npz", "-o", kit.tmp / "o"], "nothing.npz")


def test_recorded_observations_of_the_wrong_shape(kit, capsys):
    import numpy as np

    contract = kit.contract("h1", "pim")
    ckpt = kit.pimd_checkpoint("p.pt", kit.model(contract), contract)
    rec = kit.tmp / "rec.npz"
    np.savez(rec, obs_history=np.zeros((4, 10), np.float32), heights=np.zeros((4, 96), np.float32))
    refuse(capsys, [ckpt, "--recorded", rec, "-o", kit.tmp / "o"],
           "rec.npz: array 'obs_history' has shape (4, 10) float32, expected float (N, 396)")
    np.savez(rec, obs_history=np.zeros((4, 396), np.float32))
    refuse(capsys, [ckpt, "--recorded", rec, "-o", kit.tmp / "o"], "rec.npz: missing array 'heights'")
    assert not (kit.tmp / "o.onnx").exists()


@pytest.mark.parametrize("argv, says", [
    (["--check", "abc"], "argument --check: invalid int value: 'abc'"),
    (["x.pt", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_a_bad_flag_is_one_line_and_exit_2(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and err.startswith("pimd-export: ") and says in err and "\n" not in err


def test_an_output_that_cannot_be_written_is_refused_before_the_export(kit, capsys):
    (kit.tmp / "afile").write_text("x")
    missing = kit.tmp / "missing"
    for out, says in ((missing / "p", f"-o {missing / 'p.onnx'}: folder {missing} does not exist"),
                      (kit.tmp / "afile" / "p", "afile is a file, not a folder")):
        refuse(capsys, ["--stand", "--robot", "h1", "-o", out], says)


def test_an_output_folder_takes_the_default_name_inside_it(kit, capsys):
    (kit.tmp / "policies").mkdir()
    assert main(["--stand", "--robot", "h1", "-o", str(kit.tmp / "policies")]) == 0
    assert (kit.tmp / "policies" / "h1_stand.onnx").is_file() and (kit.tmp / "policies" / "h1_stand.pt").is_file()
