"""Per-tick cost of the GR-1 driver.

Ankle part: both parallel ankles mapped per 50 Hz tick (forward of the measured motor angles and
inverse of the commanded pose, each returning its velocity/torque Jacobian), along a moving
walking-like trajectory, next to a baseline timed in the same run: a plain numpy closed-form
inverse of both ankles (no Pinocchio, no forward solve, no Jacobian), the least any mapping has
to do per tick.

Driver part: the whole GR-1 driver over FSA-UDP on loopback, ``read()`` + ``write()`` per tick
(32 state requests and replies, the IMU, the ankle mapping both ways, 32 setpoints), paced at
50 Hz against the FSA face in a separate process serving a still robot; baseline, interleaved
tick by tick against the same server: the bare datagrams (32 pre-encoded read requests, their
32 replies received but not decoded, 32 pre-encoded setpoints).

    python bench/gr1_driver.py [--variant T1|T2|T3] [--ticks N] [--driver-ticks N] [--json]

With --json the last stdout line is one JSON object; `ankle_p99_ms` (target <= 0.2 ms) and
`driver_tick_p99_ms` are the figures to hold.
"""
from __future__ import annotations

import argparse
import gc
import json
import socket
import subprocess
import sys
import time

import numpy as np

from pimd.argparse_oneline import OneLineParser
from pimd.drivers.gr1.ankle import AnkleGeometry, AnklePair

DT = 0.02  # 50 Hz


def trajectory(ticks: int) -> np.ndarray:
    """(ticks, 2, 2) poses: pitch swings through most of its range, roll about +-0.3 rad,
    the legs half a cycle apart."""
    t = np.arange(ticks) * DT
    pose = np.empty((ticks, 2, 2))
    for side, phase in enumerate((0.0, np.pi)):
        pose[:, side, 0] = -0.3 + 0.55 * np.sin(2 * np.pi * 0.9 * t + phase)
        pose[:, side, 1] = 0.3 * np.sin(2 * np.pi * 0.6 * t + phase)
    return pose


def closed_form_inverse(geometry: AnkleGeometry):
    """Baseline: both ankles' crank angles from (pitch, roll) by plain numpy, one call per tick."""
    mirror = np.array([1.0, -1.0])  # left, right
    pivots = np.array([[geometry.crank_pivot_upper, geometry.crank_pivot_lower]] * 2)
    ends = np.array([[geometry.rod_end_upper, geometry.rod_end_lower]] * 2)
    pivots[:, :, 1] *= mirror[:, None]
    ends[:, :, 1] *= mirror[:, None]
    tip = geometry.crank_tip_at_zero()
    lengths = np.array([geometry.rod_length_upper, geometry.rod_length_lower])
    const = tip @ tip - lengths**2

    def solve(pose: np.ndarray) -> np.ndarray:
        cp, sp = np.cos(pose[:, 0])[:, None], np.sin(pose[:, 0])[:, None]
        cr, sr = np.cos(pose[:, 1])[:, None], np.sin(pose[:, 1])[:, None]
        x, y, z = ends[..., 0], ends[..., 1], ends[..., 2]
        y1, z1 = cr * y - sr * z, sr * y + cr * z  # Rx(roll)
        d = np.stack((cp * x + sp * z1, y1, -sp * x + cp * z1), axis=-1) - pivots  # Ry(pitch)
        a = d[..., 0] * tip[0] + d[..., 2] * tip[2]
        b = d[..., 0] * tip[2] - d[..., 2] * tip[0]
        c = 0.5 * (np.einsum("...i,...i->...", d, d) + const)
        return np.arctan2(b, a) + np.arccos(np.clip(c / np.hypot(a, b), -1.0, 1.0))

    return solve


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def measure_ankle(variant: str, ticks: int) -> dict:
    geometry = AnkleGeometry.for_variant(variant)
    pair = AnklePair(geometry)
    poses = trajectory(ticks + 1)
    # The measured motors trail the command by one tick, as a tracking actuator would.
    measured = np.array([pair.inverse(p).motors for p in poses])
    baseline = closed_form_inverse(geometry)
    for i in range(min(50, ticks)):  # warm-up (and the warm start)
        pair.forward(measured[i])
        pair.inverse(poses[i])
        baseline(poses[i])

    tick_s, base_s, worst_error, clamped = [], [], 0.0, 0
    gc.collect()
    for i in range(1, ticks + 1):
        t0 = time.perf_counter()
        state = pair.forward(measured[i - 1])
        command = pair.inverse(poses[i])
        t1 = time.perf_counter()
        baseline(poses[i])
        t2 = time.perf_counter()
        tick_s.append(t1 - t0)
        base_s.append(t2 - t1)
        worst_error = max(worst_error, float(np.abs(state.pose - poses[i - 1]).max()))
        clamped += int(state.clamped.any() or command.clamped.any())
    ms = 1e3
    return {
        "variant": variant,
        "ticks": ticks,
        "ankle_p50_ms": pct(tick_s, 50) * ms,
        "ankle_p99_ms": pct(tick_s, 99) * ms,
        "ankle_max_ms": max(tick_s) * ms,
        "baseline_closed_form_p50_ms": pct(base_s, 50) * ms,
        "baseline_closed_form_p99_ms": pct(base_s, 99) * ms,
        "forward_max_error_rad": worst_error,
        "clamped_ticks": clamped,
    }


def serve_still_robot(variant: str) -> None:
    """Child process: the FSA face serving a robot standing still in the default pose; prints
    its endpoints, serves until stdin closes."""
    from pimd.drivers.base import ImuState, RobotState
    from pimd.drivers.gr1.fsa_face import FsaFace
    from pimd.robot_config import load_robot_config

    robot = load_robot_config("gr1", variant)
    face = FsaFace(robot)
    endpoints = face.open()
    q = np.array([robot.default_pose[j] for j in robot.joint_names])
    n = len(q)
    face.publish(RobotState(0.0, q, np.zeros(n), np.zeros(n),
                            ImuState(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), np.array([0.0, 0.0, 9.81]))))
    print(json.dumps({"robot": "gr1", "transport": "fsa-udp", **endpoints}), flush=True)
    sys.stdin.read()
    face.close()


class BareExchange:
    """Baseline: the datagrams of one tick and nothing else."""

    def __init__(self, endpoints: dict):
        from pimd.drivers.gr1.fsa_protocol import FsaCommand, encode_position_setpoint, encode_request

        self.addresses = [(a["ip"], a["port"]) for a in endpoints["actuators"].values()]
        self.read = encode_request(FsaCommand.READ_PVC)
        self.setpoint = encode_position_setpoint(0.0)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.lost = 0

    def tick(self) -> None:
        for a in self.addresses:
            self.sock.sendto(self.read, a)
        for _ in self.addresses:
            try:
                self.sock.recvfrom(64)
            except socket.timeout:
                self.lost += 1
                break
        for a in self.addresses:
            self.sock.sendto(self.setpoint, a)


def measure_driver(variant: str, ticks: int) -> dict:
    from pimd.drivers.base import JointCommand
    from pimd.drivers.gr1.driver import make_fsa_driver
    from pimd.robot_config import load_robot_config

    robot = load_robot_config("gr1", variant)
    server = subprocess.Popen([sys.executable, __file__, "--serve-still-robot", "--variant", variant],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        endpoints = json.loads(server.stdout.readline())
        driver = make_fsa_driver(robot, endpoints)
        driver.start()
        bare = BareExchange(endpoints)
        names = robot.joint_names
        q = np.array([robot.default_pose[j] for j in names])
        cmd = JointCommand(q=q, dq=np.zeros(len(q)), kp=np.array([robot.stand.kp[j] for j in names]),
                           kd=np.array([robot.stand.kd[j] for j in names]), tau_ff=np.zeros(len(q)))
        tick_s, bare_s, none = [], [], 0
        gc.collect()
        next_at = time.monotonic()
        for i in range(ticks + 25):  # the first 25: warm-up
            t0 = time.perf_counter()
            state = driver.read()
            driver.write(cmd)
            t1 = time.perf_counter()
            bare.tick()
            t2 = time.perf_counter()
            if i >= 25:
                tick_s.append(t1 - t0)
                bare_s.append(t2 - t1)
                none += state is None
            next_at += DT
            time.sleep(max(0.0, next_at - time.monotonic()))
        stats = driver.stats()
        driver.stop()
    finally:
        server.stdin.close()
        server.wait(timeout=10)
    ms = 1e3
    return {
        "driver_ticks": ticks,
        "driver_tick_p50_ms": pct(tick_s, 50) * ms,
        "driver_tick_p99_ms": pct(tick_s, 99) * ms,
        "driver_tick_max_ms": max(tick_s) * ms,
        "baseline_bare_udp_p50_ms": pct(bare_s, 50) * ms,
        "baseline_bare_udp_p99_ms": pct(bare_s, 99) * ms,
        "driver_reply_timeouts": stats["timeouts"],
        "driver_empty_reads": none,
        "baseline_lost": bare.lost,
    }


def main() -> None:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="T2", choices=["T1", "T2", "T3"])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--driver-ticks", type=int, default=500, help="paced at 50 Hz: 500 ticks take 10 s")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--serve-still-robot", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve_still_robot:
        serve_still_robot(args.variant)
        return
    if args.ticks < 1 or args.driver_ticks < 1:
        ap.error("--ticks and --driver-ticks must be at least 1")

    results = measure_ankle(args.variant, args.ticks)
    driver_variant = "T2" if args.variant == "T3" else args.variant  # the robot config has T1 and T2
    results.update(measure_driver(driver_variant, args.driver_ticks))
    print(f"GR-1 {results['variant']} ankles, {results['ticks']} ticks along a moving trajectory")
    print(f"  forward + inverse (+ J), both ankles: p50 {results['ankle_p50_ms']:.3f} ms  "
          f"p99 {results['ankle_p99_ms']:.3f} ms  max {results['ankle_max_ms']:.3f} ms  (target p99 <= 0.2 ms)")
    print(f"  baseline, numpy closed-form inverse:  p50 {results['baseline_closed_form_p50_ms']:.3f} ms  "
          f"p99 {results['baseline_closed_form_p99_ms']:.3f} ms")
    print(f"  forward error vs trajectory: {results['forward_max_error_rad']:.1e} rad, "
          f"clamped ticks: {results['clamped_ticks']}")
    print(f"GR-1 {driver_variant} driver over FSA-UDP on loopback, {results['driver_ticks']} ticks at 50 Hz")
    print(f"  read + write, 32 actuators + IMU:    p50 {results['driver_tick_p50_ms']:.3f} ms  "
          f"p99 {results['driver_tick_p99_ms']:.3f} ms  max {results['driver_tick_max_ms']:.3f} ms  "
          f"(reply timeouts {results['driver_reply_timeouts']})")
    print(f"  baseline, bare datagrams:            p50 {results['baseline_bare_udp_p50_ms']:.3f} ms  "
          f"p99 {results['baseline_bare_udp_p99_ms']:.3f} ms  (lost {results['baseline_lost']})")
    if args.json:
        print(json.dumps(results))


if __name__ == "__main__":
    main()
