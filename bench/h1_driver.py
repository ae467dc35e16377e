"""Per-tick cost of the H1 zenoh driver over loopback, next to bare zenoh in the same run.

Command path: ``H1Driver.write`` (map by name, encode LowCmd_, CRC, publish) vs a bare
``Publisher.put`` of an 812-byte payload (same session settings).
State path: robot-side put of a LowState_ sample -> the driver has decoded, validated and
converted it (IMU to the pelvis frame), vs put -> a bare subscriber holds the 1180 bytes.
Each sample is waited for before the next (no queueing), both paths interleaved.
Codec-only figures (no zenoh) are printed too: the full message codecs and the tick paths
the driver uses (targets-only LowCmd_ encode, LowState_ core read inside ``ingest``).

    python bench/h1_driver.py [--ticks N] [--json]

With --json the last stdout line is one JSON object (``encode_p99_us``, ``decode_p99_us``...).
"""
from __future__ import annotations

import gc
import json
import socket
import threading
import time

import numpy as np
import zenoh

from pimd.argparse_oneline import OneLineParser
from pimd.drivers.base import JointCommand
from pimd.drivers.h1.cdr import LowCmd, LowCmdEncoder, LowState, decode_lowstate, encode_lowstate
from pimd.drivers.h1.driver import H1_MOTOR_SLOTS, H1Driver, H1ZenohConfig

WAIT_S = 1.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def session(listen: list[str], connect: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


class TimedDriver(H1Driver):
    """Marks the moment a sample is fully ingested (the driver's own path, unchanged)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.done = threading.Event()
        self.t_done = 0.0

    def ingest_lowstate(self, payload: bytes, stamp: float) -> None:
        super().ingest_lowstate(payload, stamp)
        self.t_done = time.perf_counter()
        self.done.set()


def us(values) -> tuple[float, float]:
    a = np.asarray(values) * 1e6
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def sample_state(tick: int) -> LowState:
    s = LowState.zeros()
    s.tick = tick
    s.motor.q[:] = np.linspace(-0.5, 0.5, 20)
    s.imu.quaternion[:] = (0.9987503, 0.0, 0.0, 0.0499792)
    s.imu.accelerometer[:] = (0.0, 0.0, 9.81)
    return s


def measure(ticks: int) -> dict:
    port = free_port()
    robot = session([f"tcp/127.0.0.1:{port}"], [])
    bare = session([], [f"tcp/127.0.0.1:{port}"])
    driver = TimedDriver(H1_MOTOR_SLOTS, H1ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",), stop_damping_s=0.0, state_timeout_s=1.0))
    driver.start()
    try:
        got_cmd = threading.Event()
        robot.declare_subscriber("rt/lowcmd", lambda s: got_cmd.set())
        robot.declare_subscriber("bench/cmd", lambda s: got_cmd.set())
        bare_rx = threading.Event()
        bare_t = [0.0]

        def on_bare(sample):
            sample.payload.to_bytes()
            bare_t[0] = time.perf_counter()
            bare_rx.set()

        bare.declare_subscriber("bench/state", on_bare)
        state_pub = robot.declare_publisher("rt/lowstate")
        bare_state_pub = robot.declare_publisher("bench/state")
        bare_cmd_pub = bare.declare_publisher(
            "bench/cmd", priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP
        )
        n = len(driver.joint_names)
        rng = np.random.default_rng(0)
        cmd = JointCommand(q=rng.normal(0, 0.3, n), dq=np.zeros(n), kp=np.full(n, 100.0), kd=np.full(n, 2.0), tau_ff=np.zeros(n))
        states = [encode_lowstate(sample_state(t)) for t in range(1, ticks + 1)]
        cmd_bytes = bytes(812)
        state_bytes = bytes(len(states[0]))

        # routes up: both subscribers seen by both publishers
        end = time.monotonic() + 5.0
        while time.monotonic() < end and (driver.read() is None or not bare_rx.is_set()):
            state_pub.put(states[0])
            bare_state_pub.put(state_bytes)
            time.sleep(0.01)
        driver.write(cmd)

        write_t, put_t, rx_t, bare_rx_t = [], [], [], []
        gc.collect()
        for k in range(ticks):
            got_cmd.clear()
            t0 = time.perf_counter()
            driver.write(cmd)
            write_t.append(time.perf_counter() - t0)
            got_cmd.wait(WAIT_S)

            got_cmd.clear()
            t0 = time.perf_counter()
            bare_cmd_pub.put(cmd_bytes)
            put_t.append(time.perf_counter() - t0)
            got_cmd.wait(WAIT_S)

            driver.done.clear()
            t0 = time.perf_counter()
            state_pub.put(states[k])
            if driver.done.wait(WAIT_S):
                rx_t.append(driver.t_done - t0)

            bare_rx.clear()
            t0 = time.perf_counter()
            bare_state_pub.put(state_bytes)
            if bare_rx.wait(WAIT_S):
                bare_rx_t.append(bare_t[0] - t0)
        stats = driver.stats()
    finally:
        driver.stop()
        bare.close()
        robot.close()

    # codec only, no transport
    enc = LowCmdEncoder()
    msg = LowCmd.idle()
    targets = np.vstack((msg.q, msg.dq, msg.tau, msg.kp, msg.kd))
    codec_enc, codec_tgt, codec_dec, ingest = [], [], [], []
    probe = H1Driver(H1_MOTOR_SLOTS, H1ZenohConfig())
    for k in range(ticks):
        t0 = time.perf_counter()
        enc.encode(msg)
        codec_enc.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        enc.encode_targets(targets)
        codec_tgt.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        decode_lowstate(states[k])
        codec_dec.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        probe.ingest_lowstate(states[k], 0.0)
        ingest.append(time.perf_counter() - t0)

    out = {"ticks": ticks, "state_samples": len(rx_t), "accepted": stats["accepted"], "rejected": sum(stats["rejected"].values())}
    for name, values in (
        ("encode", write_t), ("put_baseline", put_t), ("decode", rx_t), ("rx_baseline", bare_rx_t),
        ("codec_encode", codec_enc), ("codec_targets", codec_tgt), ("codec_decode", codec_dec), ("ingest", ingest),
    ):
        p50, p99 = us(values)
        out[f"{name}_p50_us"], out[f"{name}_p99_us"] = round(p50, 1), round(p99, 1)
    return out


def main() -> None:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = measure(max(10, args.ticks))
    rows = (
        ("command: write (map + encode + CRC + put)", "encode", "bare put, 812 B", "put_baseline"),
        ("state: put -> decoded state", "decode", "put -> bare callback, 1180 B", "rx_baseline"),
        ("codec: LowCmd_ full encode + CRC", "codec_encode", "targets-only encode + CRC (tick path)", "codec_targets"),
        ("codec: LowState_ full decode", "codec_decode", "driver ingest (core read+checks+IMU)", "ingest"),
    )
    print(f"H1 zenoh driver over loopback, {r['ticks']} ticks (p50 / p99 in us)")
    for label, key, base_label, base in rows:
        line = f"  {label:44s} {r[key + '_p50_us']:8.1f} / {r[key + '_p99_us']:8.1f}"
        if base:
            line += f"    {base_label:38s} {r[base + '_p50_us']:8.1f} / {r[base + '_p99_us']:8.1f}"
        print(line)
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
