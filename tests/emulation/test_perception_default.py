"""The daemon's default height source for a perceptive policy is the LiDAR pipeline (simulated
Mid-360, KISS-ICP, elevation map): through the hoist, the stand-up (GR-1's head and waist move
the sensor) and into walk without a perception trip."""
import pytest

from pimd.cli import main
from pimd.emulated_run import run_emulated
from pimd.export.quiet_policy import quiet_pim_artifacts
from pimd.perception.pipeline import PerceptionPipeline
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.terrain import make_terrain


@pytest.mark.parametrize("robot", ["gr1", "h1"])
def test_perception_is_the_default_through_stand_up_into_walk(robot, tmp_path, monkeypatch):
    cfg = load_robot_config(robot)
    policy = load_policy(quiet_pim_artifacts(cfg, tmp_path / f"{robot}_pim")[0])
    seen = {}
    real = PerceptionPipeline.lockstep.__func__

    def lockstep(cls, *a, **kw):  # keep the pipeline for its stats
        seen["pipe"] = real(cls, *a, **kw)
        return seen["pipe"]

    monkeypatch.setattr(PerceptionPipeline, "lockstep", classmethod(lockstep))
    res = run_emulated(cfg, make_terrain("flat"), policy, 5.5)
    assert res["trips"] == [] and not res["fell"] and res["final_mode"] == "walk", res
    st = seen["pipe"].stats()
    assert st["joint_updates"] > 200 and st["bad_joints"] == 0  # the mount followed the measured joints
    assert st["valid_fraction"] >= 0.9 and st["frames_mapped"] >= 20


def test_ground_truth_heights_are_an_emulation_option(capsys):
    assert main(["--robot", "h1", "--heights", "ground-truth", "--duration", "1"]) == 2
    assert "--heights ground-truth is an emulation option" in capsys.readouterr().err


def test_lidar_network_settings_come_from_the_endpoints_file():
    from pimd.errors import ConfigError, PimdError
    from pimd.hardware_run import lidar_endpoints

    assert lidar_endpoints(None).host_ip == "127.0.0.1"
    cfg = lidar_endpoints({"lidar": {"host_ip": "192.168.1.50", "discovery_addr": ["192.168.1.255", 56000]}})
    assert cfg.host_ip == "192.168.1.50" and cfg.discovery_addr == ("192.168.1.255", 56000)
    with pytest.raises(ConfigError, match="lidar: field 'hostip': unknown key"):
        lidar_endpoints({"lidar": {"hostip": "192.168.1.50"}})
    with pytest.raises(PimdError, match="'lidar' must be an object"):
        lidar_endpoints({"lidar": "192.168.1.50"})
    for bad, says in (({"host_ip": "192.168.1"}, "field 'host_ip': '192.168.1' is not an IP address"),
                      ({"host_point_port": 70000}, "field 'host_point_port': port 70000 is not in 1..65535"),
                      ({"discovery_addr": ["192.168.1.255", 0]}, "field 'discovery_addr': port 0 is not in 1..65535"),
                      ({"data_type": 7}, "field 'data_type': 7 is not a point data type (1, 2 or 3)"),
                      ({"stale_after_s": -1}, "field 'stale_after_s': -1.0 is not a finite number > 0")):
        with pytest.raises(ConfigError) as e:
            lidar_endpoints({"lidar": bad})
        assert str(e.value).startswith("endpoints file: lidar: ") and says in str(e.value), str(e.value)
