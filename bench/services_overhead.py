"""What the services around the loop add to each tick, next to the tick's own compute
measured in the same run: operator bus (commands drained, heartbeat checked, state
published), MCAP recording (every stream, writer thread), watchdog and status.

The emulated H1 (lockstep, bundled stand policy) stands up and holds; an operator console
on 127.0.0.1 sends velocity and heartbeats at 20 Hz in real time meanwhile.

    python bench/services_overhead.py [--ticks N] [--json]
"""
from __future__ import annotations

import asyncio
import json
import socket
import tempfile
import threading
import time

import numpy as np
import zenoh

from pimd.argparse_oneline import OneLineParser
from pimd.cli import default_policy
from pimd.daemon_services import DaemonServices, ServicesConfig
from pimd.emulated_run import build_emulated_loop
from pimd.operator_commands import Heartbeat, Velocity, encode_command
from pimd.operator_config import OperatorBusConfig, console_zenoh_config
from pimd.recorder import RecorderConfig
from pimd.robot_config import load_robot_config
from pimd.runtime import load_policy
from pimd.sdnotify import Notifier
from pimd.terrain import make_terrain


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def console(endpoint: str, robot: str, stop: threading.Event) -> None:
    s = zenoh.open(console_zenoh_config((endpoint,)))
    try:
        seq = 0
        while not stop.wait(0.05):
            seq += 1
            for cmd in (Velocity(0.1 * (seq % 3), 0.0, 0.0), Heartbeat(seq)):
                topic, payload = encode_command(cmd)
                s.put(f"pimd/{robot}/cmd/{topic}", payload)
    finally:
        s.close()


def pct(values, q) -> float:
    return float(np.percentile(np.asarray(values), q))


def measure(ticks: int) -> dict:
    robot = load_robot_config("h1")
    loop, _ = build_emulated_loop(robot, make_terrain("flat"), load_policy(default_policy("h1")))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as rec_dir:
        cfg = ServicesConfig(operator=OperatorBusConfig(enabled=True, access_rules="", listen=(endpoint,)),
                             recording=RecorderConfig(enabled=True, directory=rec_dir))
        with DaemonServices("h1", cfg, Notifier({})) as services:
            stop = threading.Event()
            t = threading.Thread(target=console, args=(endpoint, "h1", stop))
            t.start()
            services_us: list[float] = []

            def on_tick(lp) -> None:
                t0 = time.perf_counter()
                services.on_tick(lp)
                services_us.append((time.perf_counter() - t0) * 1e6)
                if lp.ticks == 25:
                    lp.request("stand")
                time.sleep(0.001)  # let the console's samples arrive between ticks, as in real time

            loop.record_times = True
            try:
                asyncio.run(loop.run(ticks, on_tick))
            finally:
                stop.set()
                t.join()
            rec = services.recorder
            stats = services.bus.stats()
        written, dropped, files = rec.written, rec.dropped, len(rec.files)
    tick_us = np.array(loop.times.compute) * 1e6
    return {
        "ticks": ticks,
        "final_mode": loop.modes.mode.value,
        "tick_compute_us_p50": round(pct(tick_us, 50), 1),
        "tick_compute_us_p99": round(pct(tick_us, 99), 1),
        "services_us_p50": round(pct(services_us, 50), 1),
        "services_us_p99": round(pct(services_us, 99), 1),
        "services_us_max": round(max(services_us), 1),
        "commands_accepted": stats.get("accepted", 0),
        "heartbeats": stats.get("heartbeats", 0),
        "recorded_messages": written,
        "recorder_dropped": dropped,
        "recording_files": files,
    }


def main() -> None:
    p = OneLineParser(description=__doc__.splitlines()[0])
    p.add_argument("--ticks", type=int, default=1000)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    r = measure(args.ticks)
    print(f"tick compute (baseline): p50 {r['tick_compute_us_p50']} us, p99 {r['tick_compute_us_p99']} us")
    print(f"services per tick:       p50 {r['services_us_p50']} us, p99 {r['services_us_p99']} us, "
          f"max {r['services_us_max']} us")
    print(f"bus: {r['commands_accepted']} commands, {r['heartbeats']} heartbeats; recorder: "
          f"{r['recorded_messages']} messages in {r['recording_files']} file(s), {r['recorder_dropped']} dropped")
    if args.json:
        print(json.dumps(r))


if __name__ == "__main__":
    main()
