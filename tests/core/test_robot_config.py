"""Robot config validation: bad files name the file, the field and the value."""
from pathlib import Path

import pytest
import yaml

from pimd.errors import ConfigError
from pimd.robot_config import configs_dir, load_robot_config


def _write(tmp_path: Path, data) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return p


@pytest.fixture
def h1_data():
    return yaml.safe_load((configs_dir() / "robots" / "h1.yaml").read_text())


def test_bundled_configs_load():
    h1 = load_robot_config("h1")
    assert len(h1.policy.joints) == 19 and len(h1.hardware_joints) == 20 and h1.hardware_joints[9] is None
    gr1 = load_robot_config("gr1")
    assert len(gr1.joint_names) == 32 and len(gr1.policy.joints) == 23
    assert not {"head_yaw", "l_wrist_roll"} & set(gr1.policy.joints)


def test_gr1_variants_select_model_and_limits():
    t1, t2 = load_robot_config("gr1", "T1"), load_robot_config("gr1", "T2")
    assert t1.model_path.name == "gr1_t1.xml" and t2.model_path.name == "gr1_t2.xml"
    assert t1.limits["l_hip_pitch"].effort == 225.0 and t2.limits["l_hip_pitch"].effort == 135.0
    assert t2.limits["r_ankle_roll"].effort == 41.67
    assert t1.limits["l_shoulder_roll"].upper == 3.27 and t2.limits["l_shoulder_roll"].upper == 2.53
    assert t1.limits["l_knee_pitch"].velocity == 37.38 and t2.limits["l_knee_pitch"].velocity == 18.53


def test_variant_limits_name_hardware_joints(tmp_path):
    text = (configs_dir() / "robots" / "gr1.yaml").read_text().replace("      l_hip_roll: {lower: -0.09", "      l_hiproll: {lower: -0.09", 1)
    path = tmp_path / "gr1.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"field 'variants.T2.limits.l_hiproll': not a hardware joint"):
        load_robot_config(path)


def test_unknown_robot_and_variant():
    with pytest.raises(ConfigError, match="unknown robot 'go1'"):
        load_robot_config("go1")
    with pytest.raises(ConfigError, match="unknown variant 'T9'"):
        load_robot_config("gr1", "T9")


def test_unknown_key_names_file_and_field(tmp_path, h1_data):
    h1_data["safety"]["max_tilt_deg"] = 40
    p = _write(tmp_path, h1_data)
    with pytest.raises(ConfigError) as e:
        load_robot_config(p)
    assert str(p) in str(e.value) and "safety.max_tilt_deg" in str(e.value) and "unknown key" in str(e.value)


def test_missing_field(tmp_path, h1_data):
    del h1_data["policy"]["action_scale"]
    with pytest.raises(ConfigError, match=r"field 'policy.action_scale': missing"):
        load_robot_config(_write(tmp_path, h1_data))


def test_wrong_type_names_value(tmp_path, h1_data):
    h1_data["limits"]["left_knee_joint"]["effort"] = "strong"
    with pytest.raises(ConfigError, match=r"field 'limits.left_knee_joint.effort': expected a number, got 'strong'"):
        load_robot_config(_write(tmp_path, h1_data))


def test_cross_field_checks(tmp_path, h1_data):
    h1_data["default_pose"]["left_knee_joint"] = 3.0
    with pytest.raises(ConfigError, match=r"default_pose.left_knee_joint': 3.0 outside the limits"):
        load_robot_config(_write(tmp_path, h1_data))
    h1_data["default_pose"]["left_knee_joint"] = 0.8
    h1_data["policy"]["joints"].append("tail_joint")
    with pytest.raises(ConfigError, match="'tail_joint' is not a hardware joint"):
        load_robot_config(_write(tmp_path, h1_data))


def test_malformed_yaml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid YAML at line"):
        load_robot_config(_write(tmp_path, "robot: h1\n  model: [\n"))
    with pytest.raises(ConfigError, match="robot config not found"):
        load_robot_config(tmp_path / "nope.yaml")


def _set(data, dotted, value):
    *parents, leaf = dotted.split(".")
    for k in parents:
        data = data[k]
    data[leaf] = value


@pytest.mark.parametrize("field, value, says", [
    # each of these loaded before and ran: negative gains, NaN damping, a never-tripping monitor
    ("policy.kp.left_knee_joint", -200.0, "'policy.kp.left_knee_joint': -200.0 is not a finite number > 0"),
    ("policy.kd.left_knee_joint", float("nan"), "'policy.kd.left_knee_joint': nan is not a finite number >= 0"),
    ("policy.action_scale", -0.25, "'policy.action_scale': -0.25 is not a finite number > 0"),
    ("policy.history_length", 0, "'policy.history_length': 0 is not an integer >= 1"),
    ("policy.heights.nx", 0, "'policy.heights.nx': 0 is not an integer >= 1"),
    # these loaded, then filled the memory
    ("policy.heights.ny", 10**6, "'policy.heights.ny': 1000000 is more than 100 samples"),
    ("policy.history_length", 10**6, "'policy.history_length': 1000000 is more than 100 steps"),
    ("stand.damping_kd", 0.0, "'stand.damping_kd': 0.0 is not a finite number > 0"),
    ("stand.standup_s", -1.0, "'stand.standup_s': -1.0 is not a finite number > 0"),
    ("safety.max_tilt_rad", -1.0, "'safety.max_tilt_rad': -1.0 is not a finite number > 0"),
    ("safety.state_timeout_s", float("nan"), "'safety.state_timeout_s': nan is not a finite number > 0"),
    ("safety.perception_min_valid", 2.0, "'safety.perception_min_valid': 2.0 is not a number in [0, 1]"),
    ("safety.torque_saturation_ticks", 0, "'safety.torque_saturation_ticks': 0 is not an integer >= 1"),
    ("safety.overrun_window_late", 300, "'safety.overrun_window_late': 300: the window needs overrun_window_late "
                                        "<= overrun_window_ticks <= 3000 (got 300 late of 250)"),
    ("safety.overrun_window_ticks", 10**6, "'safety.overrun_window_ticks': 1000000: the window needs"),
    ("safety.odometry_velocity_error_mps", -1.0, "'safety.odometry_velocity_error_mps': -1.0 is not a finite number > 0"),
    ("safety.odometry_velocity_ticks", 0, "'safety.odometry_velocity_ticks': 0 is not an integer >= 1"),
    ("limits.left_knee_joint.velocity", float("nan"), "'limits.left_knee_joint.velocity': nan is not a finite number > 0"),
    ("lidar.pos", [0.0, float("inf"), 0.0], "'lidar.pos': (0.0, inf, 0.0) is not three finite numbers"),
    ("nominal_base_height", 0.0, "'nominal_base_height': 0.0 is not a finite number > 0"),
])
def test_values_without_meaning_name_the_field_and_value(tmp_path, h1_data, field, value, says):
    _set(h1_data, field, value)
    with pytest.raises(ConfigError) as e:
        load_robot_config(_write(tmp_path, h1_data))
    assert str(e.value).startswith(str(tmp_path / "robot.yaml")) and says in str(e.value), str(e.value)


def test_a_scheduling_section_is_checked_on_load(tmp_path, h1_data):
    h1_data["scheduling"] = {"perception": {"priority": 99}}
    with pytest.raises(ConfigError) as e:
        load_robot_config(_write(tmp_path, h1_data))
    assert str(e.value) == (f"{tmp_path / 'robot.yaml'}: field 'scheduling.perception.priority': 99 is not an integer "
                            "in [1, 98]")
    h1_data["scheduling"] = {"odometry": {"priority": 30, "cpus": [0]}}
    sched = load_robot_config(_write(tmp_path, h1_data)).scheduling
    assert sched.odometry.priority == 30 and sched.odometry.cpus == (0,) and sched.perception.priority == 50


def test_a_model_file_that_is_not_there_names_the_field(tmp_path, h1_data):
    """A copied YAML with a relative model.file looks under the bundled models, not beside the YAML."""
    h1_data["model"]["file"] = "my_h1.xml"
    with pytest.raises(ConfigError) as e:
        load_robot_config(_write(tmp_path, h1_data))
    assert str(e.value).startswith(f"{tmp_path / 'robot.yaml'}: field 'model.file': no model file at ")
    assert "my_h1.xml (a relative path is taken under the bundled" in str(e.value)


@pytest.mark.parametrize("reactions, says", [
    # an e-stop that only logs stopped nothing; a tick error damps whatever its reaction said, so
    # 'warn' there was accepted and meant nothing
    ({"estop": "warn"}, "field 'safety.reactions.estop': 'warn' would make an operator's e-stop a log line"),
    ({"tick_exception": "warn"}, "field 'safety.reactions.tick_exception': 'warn': an error in the tick always damps"),
    ({"tick_exception": "stop"}, "field 'safety.reactions.tick_exception': 'stop': an error in the tick always damps"),
])
def test_reactions_that_cannot_be_softened_are_refused_at_load(tmp_path, h1_data, reactions, says):
    h1_data["safety"]["reactions"] = reactions
    with pytest.raises(ConfigError) as e:
        load_robot_config(_write(tmp_path, h1_data))
    assert str(e.value).startswith(str(tmp_path / "robot.yaml")) and says in str(e.value), str(e.value)
    h1_data["safety"]["reactions"] = {k: "damp" for k in reactions}
    assert load_robot_config(_write(tmp_path, h1_data)).safety.reaction("estop") == "damp"
