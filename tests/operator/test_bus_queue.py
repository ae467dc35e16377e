"""The bus's hand-over to the tick: order, rate limits, bounded queue, e-stop never lost,
heartbeat age, velocity time-out. `receive` is what zenoh's callback calls."""
import json

from pimd.operator_bus import OperatorBus
from pimd.operator_commands import EStop, ModeRequest, Reset, Velocity
from pimd.operator_config import OperatorBusConfig


class FakeClock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _bus(**kw):
    clock = FakeClock()
    cfg = OperatorBusConfig(enabled=True, access_rules="", **kw)
    return OperatorBus(cfg, "h1", clock=clock), clock


def _vel(vx):
    return json.dumps({"vx": vx, "vy": 0.0, "wz": 0.0}).encode()


def test_poll_returns_everything_in_arrival_order_once():
    bus, _ = _bus()
    bus.receive("mode", b'{"mode": "stand"}')
    bus.receive("vel", _vel(0.2))
    bus.receive("estop", b"{}")
    bus.receive("reset", b"{}")
    assert bus.poll() == [ModeRequest("stand"), Velocity(0.2, 0.0, 0.0), EStop(), Reset()]
    assert bus.poll() == []


def test_refused_payloads_are_counted_not_queued():
    bus, _ = _bus()
    bus.receive("vel", b'{"vx": 1, "vy": 0, "wz": 0, "boost": 1}')
    bus.receive("vel", b"not json")
    bus.receive("nope", b"{}")
    assert bus.poll() == []
    s = bus.stats()
    assert s["received"] == 3 and s["rejected:unknown_field"] == 1 and s["rejected:not_json"] == 1
    assert s["rejected:unknown_topic"] == 1 and "accepted" not in s


def test_rate_limit_per_key_refills_with_time():
    bus, clock = _bus(rate_limit_hz=10.0, rate_burst=3)
    for _ in range(10):
        bus.receive("vel", _vel(0.1))
    bus.receive("mode", b'{"mode": "walk"}')  # another key has its own budget
    assert len(bus.poll()) == 4 and bus.stats()["rate_limited"] == 7
    clock.t += 0.2  # two tokens back
    for _ in range(5):
        bus.receive("vel", _vel(0.1))
    assert len(bus.poll()) == 2


def test_estop_is_never_rate_limited_nor_lost_from_a_full_queue():
    bus, _ = _bus(queue_size=4, rate_limit_hz=1000.0, rate_burst=1000)
    for _ in range(6):
        bus.receive("mode", b'{"mode": "walk"}')
    bus.receive("estop", b'{"reason": "red button"}')
    out = bus.poll()
    assert out[-1] == EStop("red button") and len(out) == 5
    assert bus.stats()["queue_full"] == 2


def test_estop_keeps_its_place_against_a_later_reset():
    bus, _ = _bus(rate_limit_hz=1.0, rate_burst=1)
    bus.receive("reset", b"{}")
    for _ in range(5):
        bus.receive("estop", b"{}")
    assert bus.poll() == [Reset()] + [EStop()] * 5


def test_heartbeat_age_and_clean_end():
    bus, clock = _bus()
    assert bus.heartbeat_age() is None  # no console yet: nothing to lose
    bus.receive("heartbeat", b'{"seq": 1}')
    clock.t += 0.3
    assert abs(bus.heartbeat_age() - 0.3) < 1e-9
    bus.receive("heartbeat", b'{"seq": 2}')
    assert bus.heartbeat_age() == 0.0
    bus.receive("heartbeat", b'{"seq": 3, "end": true}')
    assert bus.heartbeat_age() is None
    assert bus.poll() == []  # heartbeats are not commands


def test_a_velocity_not_renewed_decays_to_zero_once():
    bus, clock = _bus(velocity_timeout_s=0.5)
    bus.receive("vel", _vel(0.3))
    assert bus.poll() == [Velocity(0.3, 0.0, 0.0)]
    clock.t += 0.4
    assert bus.poll() == []
    clock.t += 0.2
    assert bus.poll() == [Velocity(0.0, 0.0, 0.0)]
    clock.t += 5.0
    assert bus.poll() == []
