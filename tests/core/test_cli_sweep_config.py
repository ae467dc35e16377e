"""Bad robot configs found by the CLI sweep: each is one line naming the file, the field and the
value, exit 2, before anything runs."""
import copy

import pytest
import yaml

from pimd.cli import main
from pimd.robot_config import configs_dir
from cli_refusal import refused

H1 = yaml.safe_load((configs_dir() / "robots" / "h1.yaml").read_text())
H1["model"]["file"] = str(configs_dir() / "models" / H1["model"]["file"])  # the copy lives elsewhere


def _config(tmp_path, edit=None, text=None):
    path = tmp_path / "robot.yaml"
    if text is None:
        data = copy.deepcopy(H1)
        edit(data)
        text = yaml.safe_dump(data)
    path.write_text(text)
    return path


def test_a_key_given_twice_is_refused_not_silently_the_last(tmp_path, capsys):
    """A joint's limits pasted twice with one copy edited: plain YAML kept the last one and dropped the edit."""
    text = (configs_dir() / "robots" / "h1.yaml").read_text().replace(
        "  left_knee_joint: {lower: -0.26,", "  left_knee_joint: {lower: -0.1, upper: 1.0, velocity: 1.0, effort: 1.0}\n"
                                            "  left_knee_joint: {lower: -0.26,", 1)
    text = text.replace("file: h1.xml", f"file: {H1['model']['file']}")
    err = refused(capsys, main, ["--robot", str(_config(tmp_path, text=text)), "--emulate"])
    line = 1 + text.splitlines().index("  left_knee_joint: {lower: -0.26, upper: 2.05, velocity: 14.0, effort: 300.0}")
    assert f"robot.yaml: not valid YAML at line {line}: key 'left_knee_joint' given twice in one mapping" in err, err


def test_yaml_merge_keys_may_still_override(tmp_path):
    from pimd.typed_config import parse_yaml

    assert parse_yaml("b: &b {x: 1, y: 2}\nd: {<<: *b, x: 5}\n", "f.yaml")["d"] == {"x": 5, "y": 2}


def test_absurdly_nested_yaml_is_one_line_not_a_recursion_traceback(tmp_path, capsys):
    err = refused(capsys, main, ["--robot", str(_config(tmp_path, text="[" * 20000 + "]" * 20000)), "--emulate"])
    assert "robot.yaml: not valid YAML: nested too deeply" in err, err


def test_a_policy_joint_listed_twice_is_refused(tmp_path, capsys):
    """Two actions commanding one joint: the trainer would build a 20-action H1 policy."""
    def edit(d):
        d["policy"]["joints"].append("left_knee_joint")
    err = refused(capsys, main, ["--robot", str(_config(tmp_path, edit)), "--emulate"])
    assert "robot.yaml: field 'policy.joints': joint 'left_knee_joint' listed twice" in err, err


def test_no_policy_joints_is_refused(tmp_path, capsys):
    err = refused(capsys, main, ["--robot", str(_config(tmp_path, lambda d: d["policy"].__setitem__("joints", []))),
                            "--emulate"])
    assert "robot.yaml: field 'policy.joints': empty" in err, err


@pytest.mark.parametrize("margin", [0.43, 2.0])  # H1 hip yaw spans [-0.43, 0.43]; 2.0: degrees typed as rad
def test_a_soft_limit_margin_wider_than_a_joint_range_is_refused(tmp_path, capsys, margin):
    """Targets are clamped to [lower + m, upper - m]; with m past half a joint's range that window is
    inverted and the clamp put every hip yaw target at upper - m, outside the hard limits."""
    err = refused(capsys, main, ["--robot", str(_config(tmp_path, lambda d: d["safety"].__setitem__("soft_limit_margin",
                                                                                                margin))), "--emulate"])
    assert f"robot.yaml: field 'safety.soft_limit_margin': {margin} leaves no room inside joint 'left_hip_" in err, err
    assert "limits [-0.43, 0.43] (it is taken off both ends, in rad)" in err, err


def test_the_services_and_contract_files_share_the_strict_yaml_reader(tmp_path, capsys):
    """Both read with plain safe_load: a repeated key silently won, deep nesting was a traceback."""
    from pimd.export.contract_source import read_contract_yaml

    services = tmp_path / "services.yaml"
    services.write_text("recording: {enabled: true}\nrecording: {enabled: false}\n")
    err = refused(capsys, main, ["--robot", "h1", "--emulate", "--services", str(services)])
    assert "services.yaml: not valid YAML at line 2: key 'recording' given twice in one mapping" in err, err
    deep = tmp_path / "contract.yaml"
    deep.write_text("{a: " * 20000 + "}" * 20000)
    with pytest.raises(Exception, match="contract.yaml: not valid YAML: nested too deeply"):
        read_contract_yaml(deep)
