"""MCAP recording: channels with JSON schemas, counts read back with the mcap reader,
rotation at the size cap with a bounded number of files, drops instead of blocking."""
import asyncio
import json
import math
import threading

import numpy as np
import pytest
from mcap.reader import make_reader

from pimd.errors import ConfigError
from pimd.recorder import CHANNELS, Recorder, RecorderConfig, _RotatingWriter
from pimd.typed_config import from_dict

WALL0 = 1_700_000_000_000_000_000
N = 19


def _tick_messages(i: int) -> dict[str, dict]:
    rng = np.random.default_rng(i)
    return {
        "/state": {"seq": i, "q": rng.normal(size=N).tolist(), "dq": rng.normal(size=N).tolist(),
                   "tau": rng.normal(size=N).tolist(),
                   "imu": {"quat": [1.0, 0.0, 0.0, 0.0], "gyro": [0.0, 0.0, 0.1], "acc": [0.0, 0.0, 9.81]}},
        "/command": {"mode": "walk", "vx": 0.3, "vy": 0.0, "wz": 0.0, "reaction": None},
        "/observation": {"obs": rng.normal(size=66).tolist()},
        "/action": {"action": rng.normal(size=N).tolist()},
        "/heights": {"heights": rng.normal(size=96).tolist()},
        "/joint_command": {k: rng.normal(size=N).tolist() for k in ("q", "dq", "kp", "kd", "tau_ff")},
    }


def _record(rec: Recorder, ticks: int, dt: float = 0.02) -> int:
    n = 0
    for i in range(ticks):
        for topic, data in _tick_messages(i).items():
            n += rec.log(topic, i * dt, data)
    return n


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(ch.topic, msg.log_time, json.loads(msg.data)) for _, ch, msg in reader.iter_messages()]
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    return summary, messages, metadata


def test_a_few_hundred_ticks_read_back(tmp_path):
    rec = Recorder(RecorderConfig(enabled=True, directory=str(tmp_path)), "h1", {"joints": json.dumps(["j"] * N)},
                   wall_ns=lambda: WALL0)
    assert rec.recording
    sent = _record(rec, 300)
    rec.log("/safety", 6.0, {"kind": "trip", "tick": 300, "monitor": "estop", "value": 1.0, "threshold": 0.0,
                             "reaction": "damp", "message": "e-stop"})
    rec.close()
    assert sent == 300 * 6 and rec.dropped == 0 and rec.written == sent + 1 and rec.error is None
    assert len(rec.files) == 1 and rec.files[0].parent == tmp_path

    summary, messages, metadata = _read(rec.files[0])
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(CHANNELS)
    for topic, ch in channels.items():
        schema = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == CHANNELS[topic]
    counts = {channels[t].id: n for t, n in [(t, 300) for t in _tick_messages(0)] + [("/safety", 1)]}
    assert summary.statistics.channel_message_counts == counts
    assert metadata["pimd"]["joints"] == json.dumps(["j"] * N)

    state_times = [t for topic, t, _ in messages if topic == "/state"]
    assert state_times == [WALL0 + i * 20_000_000 for i in range(300)]  # wall clock at start + loop time
    first = next(d for topic, _, d in messages if topic == "/state")
    assert first == {**_tick_messages(0)["/state"], "t": 0.0}

    jsonschema = pytest.importorskip("jsonschema")
    for topic, _, data in messages[:50] + messages[-1:]:
        jsonschema.validate(data, CHANNELS[topic])


def test_rotation_at_the_cap_keeps_the_newest_files(tmp_path):
    cfg = RecorderConfig(enabled=True, directory=str(tmp_path), max_file_mb=0.05, max_files=3)
    others = [tmp_path / "gr1-20240101T000000Z-000.mcap", tmp_path / "h1-b-20240101T000000Z-000.mcap"]
    for p in others:
        p.write_bytes(b"another robot's file: not ours to delete")
    rec = Recorder(cfg, "h1", wall_ns=lambda: WALL0)
    sent = _record(rec, 400)
    rec.close()
    assert rec.dropped == 0
    created = rec.files
    assert len(created) > 3, "the cap never rotated"
    kept = sorted(p for p in tmp_path.glob("h1-*.mcap") if p not in others)
    assert kept == created[-3:] and all(p.exists() for p in others)
    total = 0
    for path in kept:
        assert path.stat().st_size <= cfg.max_file_bytes
        summary, messages, _ = _read(path)
        assert {c.topic for c in summary.channels.values()} == set(CHANNELS)  # every file stands alone
        total += len(messages)
    per_file = total / len(kept)
    assert per_file * len(created) == pytest.approx(sent, rel=0.35)


def test_a_slow_disk_drops_and_counts_instead_of_blocking(tmp_path, monkeypatch):
    release = threading.Event()
    real_write = _RotatingWriter.write

    def stuck_write(self, topic, log_time, data):
        release.wait(10)  # bounded: the test releases it long before
        real_write(self, topic, log_time, data)

    monkeypatch.setattr(_RotatingWriter, "write", stuck_write)
    rec = Recorder(RecorderConfig(enabled=True, directory=str(tmp_path), queue_size=16), "h1")
    accepted = _record(rec, 100)
    assert accepted <= 17 and rec.dropped == 600 - accepted
    release.set()
    rec.close()
    assert rec.written == accepted


def test_non_finite_numbers_are_written_as_null(tmp_path):
    rec = Recorder(RecorderConfig(enabled=True, directory=str(tmp_path)), "h1")
    rec.log("/action", 0.0, {"action": [1.0, math.nan, -math.inf]})
    rec.close()
    _, messages, _ = _read(rec.files[0])
    assert messages[0][2] == {"action": [1.0, None, None], "t": 0.0}


def test_a_write_error_stops_recording_without_raising(tmp_path):
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    rec = Recorder(RecorderConfig(enabled=True, directory=str(blocker / "rec")), "h1")
    rec.log("/command", 0.0, {"mode": "hold", "vx": 0.0, "vy": 0.0, "wz": 0.0, "reaction": None})
    rec.sessions[-1].thread.join(5)
    assert not rec.recording and "recording stopped" in rec.error
    assert rec.log("/command", 0.02, {"mode": "hold"}) is False
    rec.close()


def test_switching_on_and_off_makes_separate_files(tmp_path):
    rec = Recorder(RecorderConfig(directory=str(tmp_path)), "h1")
    assert not rec.recording and rec.log("/command", 0.0, {}) is False
    for _ in range(2):
        rec.set_recording(True)
        _record(rec, 5)
        rec.set_recording(False)
    rec.close()
    assert len(rec.files) == 2 and all(len(_read(p)[1]) == 30 for p in rec.files)


@pytest.mark.parametrize("data,msg", [({"max_file_mb": 0.001}, "max_file_mb"), ({"max_files": 0}, "max_files"),
                                      ({"compression": "gzip"}, "compression"), ({"dir": "x"}, "unknown key")])
def test_bad_config_is_refused(data, msg):
    with pytest.raises(ConfigError, match=msg):
        from_dict(RecorderConfig, data, "pimd.yaml", "recording")


def test_record_tick_on_the_emulated_robot(tmp_path):
    from pimd.cli import default_policy
    from pimd.emulated_run import Operator, build_emulated_loop
    from pimd.recorder import metadata_of
    from pimd.robot_config import load_robot_config
    from pimd.runtime import load_policy
    from pimd.terrain import make_terrain

    loop, emu = build_emulated_loop(load_robot_config("h1"), make_terrain("flat"), load_policy(default_policy("h1")))
    rec = Recorder(RecorderConfig(enabled=True, directory=str(tmp_path)), "h1", metadata_of(loop))
    operator = Operator(emu)
    asyncio.run(loop.run(300, lambda lp: (operator(lp), rec.record_tick(lp))))
    loop.request("damp")
    asyncio.run(loop.run(1, rec.record_tick))
    rec.close()
    assert rec.dropped == 0
    _, messages, metadata = _read(rec.files[0])
    by_topic = {}
    for topic, _, data in messages:
        by_topic.setdefault(topic, []).append(data)
    assert len(by_topic["/state"]) == len(by_topic["/command"]) == len(by_topic["/joint_command"]) == 301
    assert len(by_topic["/state"][0]["q"]) == len(json.loads(metadata["pimd"]["joints"]))
    modes = [e["mode"] for e in by_topic["/safety"] if e["kind"] == "mode"]
    assert modes[:3] == ["standup", "hold", "walk"] and modes[-1] == "damp"
    walk_ticks = sum(1 for c in by_topic["/command"] if c["mode"] == "walk")
    assert len(by_topic.get("/action", [])) == walk_ticks > 0
    assert len(by_topic["/observation"][0]["obs"]) == loop.contract.one_step_dim


def test_the_writer_thread_leaves_real_time_scheduling(tmp_path):
    """Under the service every thread starts SCHED_FIFO; the writer drops to SCHED_OTHER."""
    import os
    seen = []

    def as_fifo():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))  # this thread only
        except OSError:
            seen.append("no permission")
            return
        rec = Recorder(RecorderConfig(enabled=True, directory=str(tmp_path)), "h1")  # writer inherits FIFO
        rec.log("/command", 0.0, {"mode": "hold"})
        rec.close()
        seen.append(rec.sessions[0].policy)

    t = threading.Thread(target=as_fifo)
    t.start()
    t.join(10)
    if seen == ["no permission"]:
        pytest.skip("SCHED_FIFO not permitted here")
    assert seen == [os.SCHED_OTHER]
