"""The zenoh endpoints pimd's configs take: `<tcp|tls|udp|quic>/<host>:<port>`, an IPv6 host in
brackets, optionally followed by zenoh's `#metadata` or `?config` (e.g. `#iface=eth0`). zenoh
itself accepts `tcp/127.0.0.1` without a port at open time and then never connects: the daemon
waited, logging stale state, with no word of the typo."""
from __future__ import annotations

import re

FORM = "'<tcp|tls|udp|quic>/<host>:<port>'"
_ENDPOINT = re.compile(r"^(tcp|tls|udp|quic)/(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})([#?]\S*)?$")


def is_endpoint(ep: str) -> bool:
    m = _ENDPOINT.match(ep)
    return m is not None and int(m.group(3)) <= 65535  # 0: listen on a free port
