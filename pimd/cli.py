"""`pimd`: run the control loop on an emulated robot (or, with drivers, a real one)."""
from __future__ import annotations

import json
import logging
import math
import sys

from pimd.argparse_oneline import OneLineParser
from pimd.errors import PimdError
from pimd.robot_config import ROBOTS, configs_dir, load_robot_config


def default_policy(robot: str):
    return configs_dir() / "policies" / f"{robot}_stand.onnx"


def parser() -> OneLineParser:
    p = OneLineParser(prog="pimd", description="PIM locomotion daemon for Unitree H1 and Fourier GR-1.")
    add_robot_flags(p)
    p.add_argument("--emulate", action="store_true", help="run against the in-process MuJoCo robot")
    p.add_argument("--world-model", metavar="FILE",
                   help="with --emulate: this MJCF is the emulated robot (joints, actuators, base matched by name); "
                        "the daemon keeps the robot config's model for its kinematics")
    p.add_argument("--endpoints", metavar="FILE", help="connection settings written by pimd-emulate --write-endpoints")
    p.add_argument("--transport", help="hardware transport from the robot config (gr1: fsa-udp or can)")
    p.add_argument("--sequence", help="scripted requests, e.g. stand@0.5,walk@6,damp@20 (seconds from start)")
    p.add_argument("--terrain", help="emulated terrain (flat, the default; stairs_up, stairs_down, platform, gap, "
                                     "slope, mixed)")
    p.add_argument("--duration", type=float,
                   help="seconds to run (robot time); default 20 with --emulate, until stopped otherwise")
    add_policy_flags(p)
    p.add_argument("--realtime", action="store_true", help="pace the emulator at wall-clock time (default: lockstep)")
    p.add_argument("--services", metavar="FILE", help="operator bus and recording settings (YAML)")
    p.add_argument("--record", metavar="DIR", help="record MCAP files into DIR from the start")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on the last line")
    p.add_argument("-v", "--verbose", action="store_true", help="log mode changes and safety events")
    return p


def add_robot_flags(p: OneLineParser) -> None:
    p.add_argument("--robot", required=True, help=f"robot name ({', '.join(ROBOTS)}) or a robot config .yaml")
    p.add_argument("--variant", help="robot variant (GR-1: T1 or T2)")


def add_policy_flags(p: OneLineParser) -> None:
    """The policy, its terrain heights and the velocity command: pimd's and pimd-eval's."""
    p.add_argument("--policy", help="exported policy (.onnx or .pt); default: the bundled stand-only policy")
    p.add_argument("--heights", choices=("perception", "ground-truth"),
                   help="terrain heights for a perceptive policy: the LiDAR pipeline (default when the robot has a "
                        "LiDAR) or, in emulation, the exact terrain")
    p.add_argument("--backend", choices=("onnx", "torchscript"), help="policy runtime (default from the file suffix)")
    p.add_argument("--vx", type=float, default=0.0, help="forward velocity command, m/s")
    p.add_argument("--vy", type=float, default=0.0, help="lateral velocity command, m/s")
    p.add_argument("--wz", type=float, default=0.0, help="yaw rate command, rad/s")


def heights_source(requested: str | None, robot) -> str:
    """--heights, or its default: the LiDAR pipeline when the robot config has a LiDAR mount."""
    if requested == "perception" and robot.lidar is None:
        raise PimdError(f"{robot.source}: --heights perception needs a 'lidar' mount in the robot config")
    return requested or ("perception" if robot.lidar is not None else "ground-truth")


class StatusLine:
    """Live status on stderr: in place on a terminal, one line every few seconds otherwise."""

    def __init__(self, every_s: float = 5.0):
        self.tty = sys.stderr.isatty()
        self.every = 0.5 if self.tty else every_s
        self.next = 0.0

    def __call__(self, loop, emu=None) -> None:
        t = loop.clock.now() - loop.started_at
        if t < self.next:
            return
        self.next = t + self.every
        line = (f"t={t:6.1f}s mode={loop.modes.mode.value:<7} ticks={loop.ticks} "
                f"rate={loop.ticks / max(t, loop.clock.period):5.1f}Hz overruns={loop.clock.overruns}")
        if emu is not None:
            v = emu.base_lin_vel_world
            line += f" base_h={emu.base_height_above_terrain():.3f}m vx={v[0]:+.2f} vy={v[1]:+.2f}"
        else:
            line += f" cmd=({loop.command[0]:+.2f}, {loop.command[1]:+.2f}, {loop.command[2]:+.2f})"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        return run(args)
    except PimdError as e:
        print(f"pimd: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # before the loop's own handlers (loading, connecting): nothing was commanded yet
        print("pimd: interrupted while starting", file=sys.stderr)
        return 130


def services_config(path: str | None, record_dir: str | None):
    """Operator bus, recorder and systemd settings; bad ones raise before anything moves."""
    import dataclasses

    from pimd.daemon_services import ServicesConfig, load_services_config
    from pimd.output_paths import output_folder

    cfg = load_services_config(path) if path else ServicesConfig()
    if record_dir:
        folder = str(output_folder(record_dir, "--record"))
        cfg = dataclasses.replace(cfg, recording=dataclasses.replace(cfg.recording, enabled=True, directory=folder))
    elif cfg.recording.enabled:
        output_folder(cfg.recording.directory, f"{path}: field 'recording.directory':")
    return cfg


def check_velocity(args, limits) -> tuple[float, float, float]:
    """The command flags within the operator bus's limits: the bus clamps a live command, but a
    flag is the user's typo or a wrong unit, refused before the robot moves."""
    v = []
    for name in ("vx", "vy", "wz"):
        x, (lo, hi) = getattr(args, name), getattr(limits, name)
        if not lo <= x <= hi:  # NaN fails too
            raise PimdError(f"--{name}: {x:g} is outside [{lo:g}, {hi:g}] "
                            f"(the services config's operator.limits.{name})")
        v.append(x)
    return tuple(v)


def run(args) -> int:
    # everything is validated before anything starts
    from pimd.daemon_services import DaemonServices
    from pimd.runtime import load_policy
    from pimd.sequence import Sequence
    from pimd.terrain import make_terrain

    robot = load_robot_config(args.robot, args.variant)
    if args.duration is not None and not 0 < args.duration < math.inf:  # NaN fails too
        raise PimdError(f"--duration must be positive and finite, got {args.duration}")
    services_cfg = services_config(args.services, args.record)
    velocity = check_velocity(args, services_cfg.operator.limits)
    if args.emulate and args.endpoints:
        raise PimdError("--emulate and --endpoints exclude each other")
    if args.world_model is not None and not args.emulate:
        raise PimdError(f"--world-model {args.world_model} is an emulation option (needs --emulate)")
    if args.heights == "ground-truth" and not args.emulate:
        raise PimdError("--heights ground-truth is an emulation option (needs --emulate)")
    if args.terrain is not None and not args.emulate:  # the real robot's terrain is the real one
        raise PimdError(f"--terrain {args.terrain} is an emulation option (needs --emulate)")
    if args.transport is not None and args.emulate:
        raise PimdError(f"--transport {args.transport} is for a robot (or pimd-emulate's wire face); --emulate runs "
                        "the robot in this process")
    heights = heights_source(args.heights, robot)
    sequence = Sequence.parse(args.sequence) if args.sequence else None
    duration = args.duration if args.duration is not None else (20.0 if args.emulate else None)
    if sequence is not None and duration is not None and sequence.steps and sequence.steps[-1][0] >= duration:
        t, name = sequence.steps[-1]
        raise PimdError(f"--sequence: step '{name}@{t:g}' comes at or after the run's end (--duration {duration:g})")
    terrain = make_terrain(args.terrain or "flat") if args.emulate else None
    policy = load_policy(args.policy or default_policy(robot.robot), args.backend)
    policy.contract.check_against(robot, str(policy.path))
    services = DaemonServices(robot.robot, services_cfg).start()
    status = StatusLine()
    try:
        if args.emulate:
            from pimd.emulated_run import run_emulated

            result = run_emulated(robot, terrain, policy, duration, velocity=velocity,
                                  realtime=args.realtime, status=status, sequence=sequence, services=services,
                                  heights=heights, world_model=args.world_model)
        else:
            from pimd.hardware_run import run_hardware

            result = run_hardware(robot, policy, args.duration, endpoints=args.endpoints, transport=args.transport,
                                  velocity=velocity, sequence=sequence, status=status,
                                  services=services)
    finally:
        services.close()
    if status.tty:
        print(file=sys.stderr)
    for k in ("robot", "terrain", "ticks", "overruns", "fell", "final_mode", "base_height_min", "distance_x"):
        print(f"{k:>16}: {result[k]}")
    for trip in result["trips"]:
        print(f"{'trip':>16}: {trip}")
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
