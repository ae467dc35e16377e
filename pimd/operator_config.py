"""Operator bus settings, its key expressions, and the zenoh session configs built from
them: the daemon's (listener, access rules, credentials) and an operator console's."""
from __future__ import annotations

import ipaddress
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from pimd.errors import ConfigError
from pimd.input_files import read_text
from pimd.operator_commands import VelocityLimits
from pimd.robot_config import configs_dir
from pimd.typed_config import check_fields
from pimd.zenoh_endpoint import FORM as ENDPOINT_FORM, is_endpoint

KEY_ROOT = "pimd"  # the shipped access rules match pimd/*/...
OPERATOR_SUBJECT = "operator"  # the rules' subject whose identities come from `operators`
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


@dataclass(frozen=True)
class UserPassword:
    """zenoh user/password authentication. The daemon checks peers against
    `dictionary_file` ('user:password' per line); a console presents `user` and the
    password read from `password_file`."""

    dictionary_file: str = ""
    user: str = ""
    password_file: str = ""

    def validate(self, where: str, path: str) -> None:
        if bool(self.user) != bool(self.password_file):
            raise ConfigError(f"{where}: field '{path}': user and password_file go together "
                              f"(got user={self.user!r}, password_file={self.password_file!r})")
        if not self.dictionary_file and not self.user:
            raise ConfigError(f"{where}: field '{path}': set dictionary_file (and/or user with password_file)")


@dataclass(frozen=True)
class TlsFiles:
    """Mutual TLS: every peer shows a certificate signed by `root_ca_certificate`; the
    access rules can then name operators by their certificate's common name."""

    root_ca_certificate: str
    certificate: str
    private_key: str


@dataclass(frozen=True)
class OperatorBusConfig:
    enabled: bool = False
    name: str = ""  # key segment: pimd/<name>/...; empty = the robot config's name
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7448",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    access_rules: str = "operator-acl.json5"  # in config/zenoh/, a path, or "" for none (loopback only)
    operators: tuple[str, ...] = ("operator",)  # usernames and/or certificate common names
    usrpwd: UserPassword | None = None
    tls: TlsFiles | None = None
    limits: VelocityLimits = field(default_factory=VelocityLimits)
    state_rate_hz: float = 5.0
    velocity_timeout_s: float = 0.5  # a velocity not renewed for this long decays to zero
    rate_limit_hz: float = 50.0  # per command key
    rate_burst: int = 10
    queue_size: int = 64

    def validate(self, where: str, path: str = "") -> None:
        def fail(name: str, msg: str) -> ConfigError:
            return ConfigError(f"{where}: field '{path + '.' if path else ''}{name}': {msg}")

        if not self.enabled:
            return  # the settings of a bus that never opens are not checked
        if self.name and not _NAME.match(self.name):
            raise fail("name", f"{self.name!r} may hold only letters, digits, '_' and '-'")
        for name in ("listen", "connect"):
            for ep in getattr(self, name):
                if not is_endpoint(ep):
                    raise fail(name, f"endpoint {ep!r} is not {ENDPOINT_FORM}")
                if ep.startswith(("tls/", "quic/")) and self.tls is None:
                    raise fail(name, f"endpoint {ep!r} needs the tls settings")
                if self.tls is not None and not ep.startswith(("tls/", "quic/")):
                    raise fail(name, f"endpoint {ep!r}: with tls set, use tls/ or quic/ endpoints only")
        if not self.listen and not self.connect:
            raise fail("listen", "no listen and no connect endpoints: no operator could ever reach the daemon")
        if self.access_rules:
            if self.usrpwd is None and self.tls is None:
                raise fail("access_rules", "the rules identify operators by username or certificate: "
                           "set usrpwd or tls (or access_rules: '' for an open bus on loopback)")
            if self.usrpwd is not None and not self.usrpwd.dictionary_file:
                raise fail("usrpwd.dictionary_file", "the daemon needs the credentials it accepts")
            if not self.operators:
                raise fail("operators", "empty: nobody could command the robot")
        else:
            for ep in self.listen + self.connect:
                if not _loopback(ep):
                    raise fail("access_rules", f"an open bus (no access rules) may only use loopback, got {ep!r}")
        check_fields(self, where, path, positive=("state_rate_hz", "velocity_timeout_s", "rate_limit_hz"),
                     count=("rate_burst", "queue_size"))


def _loopback(endpoint: str) -> bool:
    host = endpoint.split("/", 1)[1].rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Keys:
    """Key expressions of one robot on the bus."""

    robot: str

    @property
    def base(self) -> str:
        return f"{KEY_ROOT}/{self.robot}"

    def cmd(self, topic: str) -> str:
        return f"{self.base}/cmd/{topic}"

    def state(self, name: str) -> str:
        return f"{self.base}/state/{name}"

    @property
    def commands(self) -> str:
        return f"{self.base}/cmd/*"

    @property
    def alive(self) -> str:
        return f"{self.base}/alive"


def rules_path(access_rules: str) -> Path:
    p = Path(access_rules)
    return p if len(p.parts) > 1 or p.is_absolute() else configs_dir() / "zenoh" / p


def load_access_rules(access_rules: str, operators: tuple[str, ...], *, usernames: bool, common_names: bool) -> dict:
    """The `access_control` block of a json5 rules file, with the identities of subject
    'operator' (if the file has one) replaced by `operators`."""
    path = rules_path(access_rules)
    text = read_text(path, "access rules file")
    try:
        acl = json.loads(zenoh.Config.from_json5(text).get_json("access_control"))
    except (zenoh.ZError, ValueError) as e:  # zenoh parses json5 and checks the ACL's shape
        raise ConfigError(f"{path}: not valid zenoh access rules: {' '.join(str(e).split())[:200]}") from None
    if not isinstance(acl, dict) or not acl.get("enabled"):
        raise ConfigError(f"{path}: field 'access_control.enabled': must be true in a rules file")
    for subject in acl.get("subjects") or []:
        if subject.get("id") == OPERATOR_SUBJECT:
            for key in ("usernames", "cert_common_names"):
                subject.pop(key, None)
            if usernames:
                subject["usernames"] = list(operators)
            if common_names:
                subject["cert_common_names"] = list(operators)
    return acl


def _read_secret(path: str, what: str) -> str:
    return read_text(path, what).strip()


def _insert(conf: zenoh.Config, values: dict[str, Any]) -> zenoh.Config:
    for key, value in values.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def daemon_zenoh_config(cfg: OperatorBusConfig) -> zenoh.Config:
    conf = zenoh.Config()
    values: dict[str, Any] = {
        "mode": "peer",
        "listen/endpoints": list(cfg.listen),
        "connect/endpoints": list(cfg.connect),
        "scouting/multicast/enabled": cfg.multicast_scouting,
    }
    if cfg.access_rules:
        values["access_control"] = load_access_rules(cfg.access_rules, cfg.operators, usernames=cfg.usrpwd is not None,
                                                     common_names=cfg.tls is not None)
    if cfg.usrpwd is not None:
        auth: dict[str, str] = {}
        if cfg.usrpwd.dictionary_file:
            if not Path(cfg.usrpwd.dictionary_file).is_file():
                raise ConfigError(f"{cfg.usrpwd.dictionary_file}: credentials dictionary not found")
            auth["dictionary_file"] = cfg.usrpwd.dictionary_file
        if cfg.usrpwd.user:
            auth["user"] = cfg.usrpwd.user
            auth["password"] = _read_secret(cfg.usrpwd.password_file, "password file")
        values["transport/auth/usrpwd"] = auth
    if cfg.tls is not None:
        values["transport/link/tls"] = _tls(cfg.tls, listen=True)
    return _insert(conf, values)


def _tls(t: TlsFiles, *, listen: bool) -> dict[str, Any]:
    for p in (t.root_ca_certificate, t.certificate, t.private_key):
        if not Path(p).is_file():
            raise ConfigError(f"{p}: TLS file not found")
    out = {"root_ca_certificate": t.root_ca_certificate, "enable_mtls": True,
           "connect_certificate": t.certificate, "connect_private_key": t.private_key}
    if listen:
        out |= {"listen_certificate": t.certificate, "listen_private_key": t.private_key}
    return out


def console_zenoh_config(connect: tuple[str, ...], *, user: str = "", password_file: str = "",
                         tls: TlsFiles | None = None) -> zenoh.Config:
    """An operator console (pimd-ctl, tests): connects, never listens, never scouts."""
    values: dict[str, Any] = {
        "mode": "peer",
        "connect/endpoints": list(connect),
        "listen/endpoints": [],
        "scouting/multicast/enabled": False,
    }
    if user:
        values["transport/auth/usrpwd"] = {"user": user, "password": _read_secret(password_file, "password file")}
    if tls is not None:
        values["transport/link/tls"] = _tls(tls, listen=False)
    return _insert(zenoh.Config(), values)
