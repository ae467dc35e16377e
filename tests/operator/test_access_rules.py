"""The shipped access rules on real zenoh sessions (127.0.0.1): the operator identity is
obeyed; another authenticated peer may watch but its commands never arrive; a peer
without credentials does not get in at all."""
import json
import shutil
import subprocess
import time

import pytest
import zenoh

from pimd.errors import ConfigError
from pimd.operator_bus import OperatorBus
from pimd.operator_commands import ModeRequest, Velocity
from pimd.operator_config import (OperatorBusConfig, TlsFiles, UserPassword, console_zenoh_config, daemon_zenoh_config,
                                  load_access_rules, rules_path)

VEL = json.dumps({"vx": 0.3, "vy": 0.0, "wz": 0.0})


def _drain(bus, wait_for, n):
    got = []
    wait_for(lambda: got.extend(bus.poll()) or len(got) >= n)
    return got


def test_operator_is_obeyed_viewer_is_ignored(bus, console, wait_for):
    """The viewer's silence is measured against the operator's answer: both publishers are declared
    together, the operator's is offered the daemon's command subscriber (the positive control: on a slow
    machine that takes longer, and so does the wait), and the viewer's still is not, twice as long after."""
    viewer, op = console("viewer"), console("operator")
    assert [r.ok for r in viewer.liveliness().get(bus.keys.alive, timeout=2.0) if r.ok], "viewers may see the daemon"
    vpub = viewer.declare_publisher(bus.keys.cmd("vel"))
    opub = op.declare_publisher(bus.keys.cmd("vel"))
    t0 = time.monotonic()
    assert wait_for(lambda: opub.matching_status.matching), "the daemon never offered commands to the operator"
    took = time.monotonic() - t0
    assert not wait_for(lambda: vpub.matching_status.matching, timeout=max(0.5, 2 * took)), \
        "the daemon offered commands to a viewer"
    for _ in range(5):
        vpub.put(VEL)
        viewer.put(bus.keys.cmd("mode"), '{"mode": "damp"}')

    opub.put(VEL)
    op.put(bus.keys.cmd("mode"), '{"mode": "stand"}')
    got = _drain(bus, wait_for, 2)
    assert got == [Velocity(0.3, 0.0, 0.0), ModeRequest("stand")]
    assert bus.stats()["received"] == 2, "a viewer's command reached the daemon"


def test_viewer_sees_state(bus, console, wait_for):
    viewer = console("viewer")
    seen = []
    viewer.declare_subscriber(bus.keys.state("status"), lambda s: seen.append(json.loads(s.payload.to_bytes())))
    assert wait_for(lambda: bus.publish_state("status", {"mode": "hold"}) and seen, timeout=3.0)
    assert seen[0] == {"mode": "hold"}


def test_no_credentials_or_a_wrong_password_get_no_session(bus_config, bus, console, tmp_path):
    anonymous = console(None)
    assert list(anonymous.info.peers_zid()) == []
    wrong = tmp_path / "wrong.password"
    wrong.write_text("guess")
    s = zenoh.open(console_zenoh_config(bus_config.listen, user="operator", password_file=str(wrong)))
    try:
        assert list(s.info.peers_zid()) == []
        s.put(bus.keys.cmd("estop"), "{}")
    finally:
        s.close()
    assert bus.poll() == [] and bus.stats().get("received", 0) == 0


def test_ingress_rule_holds_even_if_commands_were_offered_to_everyone(bus_config, credentials, console, wait_for,
                                                                         tmp_path):
    """Defence in depth: a variant that shows the command subscriber to every peer still
    drops a viewer's commands on the way in."""
    text = rules_path("operator-acl.json5").read_text().replace(
        'rules: ["send-commands", "offer-commands"], subjects: ["operator"]',
        'rules: ["send-commands"], subjects: ["operator"] }, { rules: ["offer-commands"], subjects: ["anyone"]')
    assert "offer-commands\"], subjects: [\"anyone\"]" in text
    variant = tmp_path / "offer-to-all.json5"
    variant.write_text(text)
    cfg = OperatorBusConfig(enabled=True, listen=bus_config.listen, usrpwd=bus_config.usrpwd, access_rules=str(variant))
    with OperatorBus(cfg, "h1") as bus:
        viewer = console("viewer")
        vpub = viewer.declare_publisher(bus.keys.cmd("vel"))
        assert wait_for(lambda: vpub.matching_status.matching)
        vpub.put(VEL)
        op = console("operator")
        op.put(bus.keys.cmd("mode"), '{"mode": "walk"}')
        assert _drain(bus, wait_for, 1) == [ModeRequest("walk")]
        assert bus.stats()["received"] == 1


def test_configured_operator_names_replace_the_template():
    acl = load_access_rules("operator-acl.json5", ("alice", "bob"), usernames=True, common_names=False)
    subject = next(s for s in acl["subjects"] if s["id"] == "operator")
    assert subject["usernames"] == ["alice", "bob"] and "cert_common_names" not in subject
    assert acl["default_permission"] == "deny"


@pytest.mark.parametrize("kw,msg", [
    ({}, "set usrpwd or tls"),
    ({"access_rules": "", "listen": ("tcp/0.0.0.0:7448",)}, "may only use loopback"),
    ({"listen": ("tls/127.0.0.1:7448",), "usrpwd": UserPassword(dictionary_file="d")}, "needs the tls settings"),
    ({"listen": ("tcp/127.0.0.1",)}, "is not '<tcp|tls|udp|quic>/<host>:<port>'"),
    ({"usrpwd": UserPassword(dictionary_file="d"), "operators": ()}, "nobody could command"),
])
def test_unsafe_or_broken_settings_are_refused(kw, msg):
    with pytest.raises(ConfigError, match=msg):
        OperatorBusConfig(enabled=True, **kw).validate("operator.yaml")


def test_missing_dictionary_is_a_one_line_error(tmp_path):
    cfg = OperatorBusConfig(enabled=True, usrpwd=UserPassword(dictionary_file=str(tmp_path / "none.txt")))
    with pytest.raises(ConfigError, match="credentials dictionary not found"):
        daemon_zenoh_config(cfg)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_mutual_tls_names_the_operator_by_certificate(tmp_path, port, wait_for):
    def run(*args):
        subprocess.run(["openssl", *args], check=True, capture_output=True, cwd=tmp_path)

    run("req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", "ca.key",
        "-out", "ca.pem", "-days", "1", "-subj", "/CN=pimd-test-ca")
    (tmp_path / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    for name in ("robot", "operator", "viewer"):
        run("req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-keyout", f"{name}.key",
            "-out", f"{name}.csr", "-subj", f"/CN={name}")
        run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
            "-out", f"{name}.pem", "-days", "1", "-extfile", "ext.cnf")

    def files(name):
        return TlsFiles(str(tmp_path / "ca.pem"), str(tmp_path / f"{name}.pem"), str(tmp_path / f"{name}.key"))

    cfg = OperatorBusConfig(enabled=True, listen=(f"tls/127.0.0.1:{port()}",), tls=files("robot"))
    with OperatorBus(cfg, "h1") as bus:
        sessions = [zenoh.open(console_zenoh_config(cfg.listen, tls=files(n))) for n in ("viewer", "operator")]
        try:
            for s, mode in zip(sessions, ("damp", "stand")):
                assert list(s.info.peers_zid()), "TLS session did not come up"
                s.put(bus.keys.cmd("mode"), json.dumps({"mode": mode}))
            assert _drain(bus, wait_for, 1) == [ModeRequest("stand")]
            assert bus.stats()["received"] == 1
        finally:
            for s in sessions:
                s.close()


def test_a_taken_port_is_a_one_line_error(bus_config, bus):
    from pimd.errors import PimdError
    with pytest.raises(PimdError, match=r"operator bus: zenoh could not open \(tcp/127.0.0.1:\d+\)"):
        OperatorBus(bus_config, "h1").open()
