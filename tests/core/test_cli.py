"""`pimd` bad input: exit code 2 and one line naming the problem, before anything starts."""
import json
import subprocess
import sys
import warnings

import pytest
import yaml

from pimd.cli import main
from pimd.robot_config import configs_dir


def _run(args: list[str], capsys) -> tuple[int, list[str]]:
    with pytest.raises(SystemExit) as e:
        raise SystemExit(main(args))
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    return e.value.code, err


def test_unknown_robot(capsys):
    code, err = _run(["--robot", "go1", "--emulate"], capsys)
    assert code == 2 and len(err) == 1 and "unknown robot 'go1'" in err[0]


def test_unknown_terrain(capsys):
    code, err = _run(["--robot", "h1", "--emulate", "--terrain", "lava"], capsys)
    assert code == 2 and len(err) == 1 and "unknown terrain 'lava'" in err[0] and "stairs_up" in err[0]


def test_missing_and_malformed_config(tmp_path, capsys):
    code, err = _run(["--robot", str(tmp_path / "none.yaml"), "--emulate"], capsys)
    assert code == 2 and len(err) == 1 and "none.yaml: robot config not found" in err[0]
    bad = tmp_path / "bad.yaml"
    data = yaml.safe_load((configs_dir() / "robots" / "h1.yaml").read_text())
    data["policy"]["action_scale"] = "quarter"
    bad.write_text(yaml.safe_dump(data))
    code, err = _run(["--robot", str(bad), "--emulate"], capsys)
    assert code == 2 and len(err) == 1
    assert str(bad) in err[0] and "policy.action_scale" in err[0] and "'quarter'" in err[0]


def test_artifact_for_the_wrong_robot(capsys):
    gr1_policy = configs_dir() / "policies" / "gr1_stand.onnx"
    code, err = _run(["--robot", "h1", "--emulate", "--policy", str(gr1_policy)], capsys)
    assert code == 2 and len(err) == 1 and "policy is for robot 'gr1', config is 'h1'" in err[0]


def test_not_a_policy_file(tmp_path, capsys):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    code, err = _run(["--robot", "h1", "--emulate", "--policy", str(junk)], capsys)
    assert code == 2 and len(err) == 1 and "junk.onnx: not a loadable ONNX model" in err[0]
    import torch

    checkpoint = tmp_path / "model_last.pt"  # a training checkpoint: torch said "file is corrupted"
    torch.save({"model_state_dict": {"w": torch.zeros(2)}}, checkpoint)
    code, err = _run(["--robot", "h1", "--emulate", "--policy", str(checkpoint)], capsys)
    assert code == 2 and len(err) == 1 and "model_last.pt: a torch checkpoint (torch.save), not an exported policy: " \
        "turn it into one with pimd-export" in err[0], err


def _widened_onnx(src, dst, extra: int) -> None:
    """The stand policy's graph with `extra` constants appended to 'actions' (the contract unchanged):
    an exporter bug, or a network trained for another joint set under this contract."""
    import numpy as np
    import onnx
    from onnx import helper, numpy_helper

    m = onnx.load(str(src))
    for node in m.graph.node:
        node.output[:] = ["core" if o == "actions" else o for o in node.output]
    m.graph.initializer.append(numpy_helper.from_array(np.zeros((1, extra), np.float32), "tail"))
    m.graph.node.append(helper.make_node("Concat", ["core", "tail"], ["actions"], axis=1))
    del m.graph.output[0].type.tensor_type.shape.dim[:]  # the shape no longer says it
    onnx.save(m, str(dst))


def _sliced_torchscript(src, dst, keep: int) -> None:
    import torch

    from pimd.contract import TORCHSCRIPT_CONTRACT_FILE

    files = {TORCHSCRIPT_CONTRACT_FILE: ""}
    inner = torch.jit.load(str(src), _extra_files=files)

    class Sliced(torch.nn.Module):
        def __init__(self, net):
            super().__init__()
            self.net = net
            self.keep = keep

        def forward(self, obs_history):
            return self.net(obs_history)[:, :self.keep]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit announces its own deprecation
        torch.jit.save(torch.jit.script(Sliced(inner)), str(dst), _extra_files=files)


def test_a_policy_whose_output_is_not_its_contracts_actions(tmp_path, capsys):
    """Refused at load, on one probe step: the tick's compiled loops write one target per action."""
    stand = configs_dir() / "policies" / "h1_stand"
    wide, short = tmp_path / "wide.onnx", tmp_path / "short.pt"
    _widened_onnx(stand.with_suffix(".onnx"), wide, 4)
    _sliced_torchscript(stand.with_suffix(".pt"), short, 15)
    for path, says in ((wide, "output 'actions' is float32 of shape (23,) per step, the contract has 19 actions"),
                       (short, "output 'actions' is float32 of shape (15,) per step, the contract has 19 actions")):
        code, err = _run(["--robot", "h1", "--emulate", "--policy", str(path)], capsys)
        assert code == 2 and len(err) == 1 and f"{path}: {says}" in err[0], err


def test_bad_flags_are_one_line_exit_2(capsys):
    code, err = _run(["--robot", "h1", "--emulate", "--duration", "soon"], capsys)
    assert code == 2 and len(err) == 1 and "--duration" in err[0]
    code, err = _run(["--robot", "h1", "--emulate", "--sequence", "jump@1"], capsys)
    assert code == 2 and len(err) == 1 and "bad step 'jump@1'" in err[0]


def test_main_job_runs_as_a_process():
    """The README's main command, short: a subprocess with --json, the summary on the last line."""
    import json

    out = subprocess.run([sys.executable, "-P", "-m", "pimd.cli", "--robot", "gr1", "--emulate", "--duration", "6", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("robot", "terrain", "ticks", "overruns", "fell", "final_mode", "base_height_min", "distance_x"):
        assert key in summary
    assert summary["robot"] == "gr1" and summary["ticks"] == 300 and not summary["fell"]
    assert summary["final_mode"] == "walk"


@pytest.mark.parametrize("flags, says", [
    (["--vx", "nan"], "--vx: nan is outside [-0.5, 1]"),
    (["--vx", "5"], "--vx: 5 is outside [-0.5, 1] (the services config's operator.limits.vx)"),
    (["--vy", "-0.31"], "--vy: -0.31 is outside [-0.3, 0.3]"),
    (["--wz", "inf"], "--wz: inf is outside [-1, 1]"),
    (["--duration", "nan"], "--duration must be positive and finite, got nan"),
    (["--duration", "inf"], "--duration must be positive and finite, got inf"),
    (["--sequence", "stand@nan"], "--sequence: bad time 'nan' in step 'stand@nan'"),
    (["--sequence", "walk@-1"], "--sequence: bad time '-1' in step 'walk@-1'"),
    (["--sequence", ","], "--sequence: ',' has no steps"),  # ran the whole duration in passive, saying nothing
    (["--sequence", "stand@0.5,walk@25"], "--sequence: step 'walk@25' comes at or after the run's end (--duration 20)"),
    (["--transport", "can"], "--transport can is for a robot (or pimd-emulate's wire face)"),
    (["--du", "5"], "unrecognized arguments: --du 5"),  # abbreviations are refused: --v must not mean --vx
    (["--policy", "."], ".: is a folder, not a policy file (.onnx or .pt)"),
    (["--record", __file__], f"--record {__file__}: is a file; give a folder"),
])
def test_bad_commands_are_refused_before_the_robot_moves(flags, says, capsys):
    """A NaN command walked the emulated GR-1 into a nan_observation trip and a collapse in damping;
    5 m/s is far outside what a policy was trained on. The operator bus clamps its live commands, a
    flag is refused."""
    code, err = _run(["--robot", "gr1", "--emulate", *flags], capsys)
    assert code == 2 and len(err) == 1 and says in err[0], err


def test_robot_only_and_emulation_only_flags_are_not_mixed(tmp_path, capsys):
    code, err = _run(["--robot", "gr1", "--terrain", "stairs_up"], capsys)
    assert code == 2 and len(err) == 1 and "--terrain stairs_up is an emulation option (needs --emulate)" in err[0], err
    endpoints = tmp_path / "gr1.json"
    endpoints.write_text(json.dumps({"robot": "gr1", "transport": "can"}))
    code, err = _run(["--robot", "gr1", "--endpoints", str(endpoints), "--transport", "fsa-udp"], capsys)
    assert code == 2 and len(err) == 1 and "--transport fsa-udp: the endpoints file serves 'can'" in err[0], err
    endpoints.write_text(json.dumps({"robot": "gr1", "variant": "T2", "transport": "can"}))
    code, err = _run(["--robot", "gr1", "--endpoints", str(endpoints)], capsys)
    says = "field 'variant': the emulator serves gr1 T2, this config is T1"
    assert code == 2 and len(err) == 1 and says in err[0], err


def test_command_limits_come_from_the_services_config(tmp_path, capsys):
    cfg = tmp_path / "services.yaml"
    cfg.write_text(yaml.safe_dump({"operator": {"limits": {"vx": [-0.5, 0.3]}}}))
    code, err = _run(["--robot", "gr1", "--emulate", "--services", str(cfg), "--vx", "0.4"], capsys)
    assert code == 2 and len(err) == 1 and "--vx: 0.4 is outside [-0.5, 0.3]" in err[0], err


@pytest.mark.parametrize("flags, says", [
    (["--duration", "nan"], "pimd-emulate: --duration must be positive and finite, got nan"),
    (["--duration", "-1"], "pimd-emulate: --duration must be positive and finite, got -1.0"),
    (["--transport", "warp"], "pimd-emulate: unknown transport 'warp' for gr1 (known: fsa-udp, can)"),
    # checked before the wire faces start their threads: a failed write at that point hung the process
    (["--write-endpoints", "/"], "pimd-emulate: --write-endpoints /: is a folder; give a file path"),
    (["--write-endpoints", "/nonexistent-dir/gr1.json"],
     "pimd-emulate: --write-endpoints /nonexistent-dir/gr1.json: folder /nonexistent-dir does not exist"),
    (["--summary", "/"], "pimd-emulate: --summary /: is a folder; give a file path"),
])
def test_pimd_emulate_refuses_bad_flags_before_serving(flags, says, capsys):
    from pimd.drivers.emulate_cli import main as emulate

    assert emulate(["--robot", "gr1", *flags]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert err == [says]


@pytest.mark.timeout(60)
def test_pimd_emulate_closes_its_servers_when_it_cannot_start(tmp_path, monkeypatch, capsys):
    """A failure after the wire face opened (here: the disk refuses the endpoints file) once left
    its threads running after the traceback: the process never exited."""
    import threading

    import pimd.drivers.wire_emulator as wire
    from pimd.drivers.emulate_cli import main as emulate

    def refuse(*_args, **_kw):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(wire, "write_endpoints", refuse)
    before = set(threading.enumerate())
    out = tmp_path / "h1.json"
    assert emulate(["--robot", "h1", "--lidar", "off", "--write-endpoints", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert err == [f"pimd-emulate: --write-endpoints {out}: No space left on device"]
    left = [t for t in set(threading.enumerate()) - before if t.is_alive() and not t.daemon]
    assert left == [], left


def test_ctrl_c_while_starting_is_one_line_and_exit_130(monkeypatch, capsys):
    from pimd import cli

    def interrupted(args):
        raise KeyboardInterrupt  # Ctrl-C while the policy loads or the driver connects

    monkeypatch.setattr(cli, "run", interrupted)
    assert cli.main(["--robot", "gr1", "--emulate"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["pimd: interrupted while starting"]
