"""`pimd-emulate`: the MuJoCo robot behind its own wire protocol on loopback, for the real drivers."""
from __future__ import annotations

import json
import logging
import math
import signal
import sys
import threading

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError
from pimd.output_paths import output_file
from pimd.robot_config import ROBOTS, load_robot_config

# robot -> transport -> "module:factory"; factory(robot_cfg, args) -> WireFace
FACES = {
    "h1": {"zenoh": "pimd.drivers.h1.emulator_face:make_face"},
    "gr1": {"fsa-udp": "pimd.drivers.gr1.fsa_face:make_face", "can": "pimd.drivers.gr1.can_face:make_face"},
}


def parser() -> OneLineParser:
    p = OneLineParser(prog="pimd-emulate", description="Serve an emulated robot over its wire protocol on loopback.")
    p.add_argument("--robot", required=True, help=f"robot name ({', '.join(ROBOTS)}) or config .yaml")
    p.add_argument("--variant", help="robot variant (GR-1: T1 or T2)")
    p.add_argument("--transport", help="h1: zenoh (default); gr1: fsa-udp (default) or can")
    p.add_argument("--imu", choices=("udp", "hipnuc"),
                   help="gr1: the IMU over a UDP request/reply (default), or as the robot's HiPNUC unit: "
                        "0x91 frames at 500 Hz on a serial pty (the endpoints file names the device)")
    p.add_argument("--terrain", default="flat")
    p.add_argument("--world-model", metavar="FILE",
                   help="this MJCF is the emulated robot (joints, actuators, base matched by name by the config's)")
    p.add_argument("--lidar", choices=("auto", "off"), default="auto",
                   help="serve the simulated Mid-360 (auto: when the robot config has a LiDAR mount; "
                        "the terrain then stands in a hall, whose walls the odometry needs)")
    p.add_argument("--duration", type=float, default=3600.0, help="seconds to serve")
    p.add_argument("--write-endpoints", metavar="FILE", help="write the connection settings served here")
    p.add_argument("--summary", metavar="FILE", help="write ground truth and counters as JSON at exit")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    import importlib

    args = parser().parse_args(argv)
    stop = threading.Event()
    stopped_by: list[int] = []

    def on_signal(signum, _frame):
        stopped_by.append(signum)
        stop.set()

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        from pimd.drivers.emulator import Emulator
        from pimd.drivers.lidar_face import LidarFace
        from pimd.drivers.wire_emulator import serve, write_endpoints
        from pimd.perception.scripted_motion import hall
        from pimd.terrain import make_terrain

        if not 0 < args.duration < math.inf:  # NaN fails too
            raise PimdError(f"--duration must be positive and finite, got {args.duration}")
        for flag, path in (("--write-endpoints", args.write_endpoints), ("--summary", args.summary)):
            if path:  # checked before the faces' servers start: a failure later would leave them running
                output_file(path, flag)
        robot = load_robot_config(args.robot, args.variant)
        if args.imu and robot.robot != "gr1":
            raise PimdError(f"--imu {args.imu}: only the gr1 faces serve a choice of IMU, not {robot.robot}")
        faces = FACES[robot.robot]
        transport = args.transport or next(iter(faces))
        if transport not in faces:
            raise PimdError(f"unknown transport '{transport}' for {robot.robot} (known: {', '.join(faces)})")
        terrain = make_terrain(args.terrain)
        with_lidar = args.lidar == "auto" and robot.lidar is not None
        if with_lidar:
            terrain = hall(terrain)
        module, factory = faces[transport].split(":")
        face = getattr(importlib.import_module(module), factory)(robot, args)
        # a face whose robot model differs from the config's (GR-1: closed-chain ankles) builds it
        make_emulator = getattr(face, "make_emulator", None)
        if make_emulator is not None and args.world_model is not None:
            raise PimdError(f"--world-model {args.world_model}: the {transport} face emulates its own model "
                            f"(the closed-chain ankles its motors drive)")
        emulator = make_emulator(terrain) if make_emulator is not None else Emulator(robot, terrain,
                                                                                      model_path=args.world_model)
        endpoints = face.open()
        lidar = None
        try:  # the faces run threads of their own: anything failing from here closes them, or the process hangs
            lidar = LidarFace(robot, emulator) if with_lidar else None
            if lidar is not None:
                endpoints["lidar"] = lidar.open()
            # from here a stop is a normal one (serve returns at once, the summary is written): before the
            # endpoints go out, which is when whoever started this may send it
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, on_signal)
            if args.write_endpoints:
                try:
                    write_endpoints(args.write_endpoints, robot.robot, transport, endpoints, robot.variant)
                except OSError as e:  # checked writable above; the disk may still refuse
                    raise PimdError(f"--write-endpoints {args.write_endpoints}: {e.strerror or e}") from None
        except BaseException:
            face.close()
            if lidar is not None:
                lidar.close()
            raise
        print(f"pimd-emulate: {robot.robot} over {transport}: {json.dumps(endpoints)}", file=sys.stderr, flush=True)
    except PimdError as e:
        print(f"pimd-emulate: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # while loading: nothing serves yet (the faces close themselves above)
        print("pimd-emulate: interrupted while starting", file=sys.stderr)
        return 130
    result = serve(emulator, face, args.duration, stop=stop, lidar=lidar)
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(result, f)
    print(json.dumps(result))
    return 130 if stopped_by[:1] == [signal.SIGINT] else 0  # SIGTERM is a normal stop (systemctl, the tests)


if __name__ == "__main__":
    sys.exit(main())
