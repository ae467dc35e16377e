"""Perception figures per 20k-point frame (a Mid-360 at 200,000 points/s, 10 Hz).

1. Accuracy (lockstep emulation, simulated Mid-360 with 2 cm range noise, KISS-ICP odometry,
   not ground truth): the H1 is moved kinematically (its root qpos set each tick, its legs
   bent so that the soles stand on the terrain, a walking sway and a slow heading oscillation
   added; the joint positions are handed to the pipeline each tick, as a driver's measurements:
   --no-joints leaves the sensor at the default pose and the map without the foot anchor) along a scripted
   path toward, up and down 15 cm stairs and onto a 0.4 m platform, inside a hall of walls
   (--bare: without them; KISS-ICP then cannot see motion along the floor and fails). Every
   tick the 96 sampled heights relative to the estimated base are compared with the exact
   terrain heights relative to the true base, stair edges included. Map update and sampling
   times come from the same run; the baseline for sampling is the ground-truth height source
   (GroundTruthHeights) timed in the same ticks. Odometry drift: final base position error.
   --truth-poses: the same run with the true sensor poses in place of KISS-ICP, which splits
   the map's own error from the odometry's. --start-x X starts the robot X m along the course
   (the first riser is at 2 m): closer than the LiDAR's blind zone (about 1.3 m), the start-up
   footprint prior's flat ground covers the first step until the robot has walked onto it.
   --stand-s S: stand S s (not compared) before walking: KISS-ICP drifts also while the sensor
   is still, and the map must hold through it.
2. Wire run (real time): the same robot and sensor in a separate process sending SDK2 packets
   to 127.0.0.1, the perception worker and the KISS-ICP process running, and a light 50 Hz
   loop on a RealtimeClock in this process calling sample() every tick: its period jitter
   p99, with the same loop without perception as the baseline; frame -> heights end-to-end
   p50/p95 (KISS-ICP included) over the last 100 frames, from the worker. Perception and the
   emulated sensor are pinned to the last CPU, the loop's left to the others (--no-pin: no pinning).
The machine is shared: its load average and a fixed reference workload are printed first.

    python bench/perception.py [--seconds-wire 12] [--fill min|nearest|max] [--bare] [--truth-poses] [--no-joints]
        [--seeds N] [--start-x X] [--stand-s S] [--skip-wire] [--no-pin] [--json]
"""
from __future__ import annotations

import asyncio
import dataclasses
import json
import math
import multiprocessing as mp
import os
import time

import numpy as np

from pimd.argparse_oneline import OneLineParser
from pimd.clock import RealtimeClock
from pimd.contract import PolicyContract
from pimd.heights import GroundTruthHeights
from pimd.perception.mid360 import Mid360Config
from pimd.perception.pipeline import PerceptionConfig, PerceptionPipeline
from pimd.perception.sampler import FillConfig
from pimd.perception.simulated_mid360 import EmulatorPorts, Mid360Emulator, SimulatedMid360, SimulatedMid360Config
from pimd.robot_config import load_robot_config
from pimd.perception.scripted_motion import ScriptedRobot, WalkPath, hall
from pimd.terrain import Box, Terrain

DT = 0.02
PATH = WalkPath(speed=0.5, stand_s=1.0, goal_x=7.2)  # toward, up, down the stairs, onto the platform


def course(walls: bool = True) -> Terrain:
    """Floor, 4 risers of 0.15 m up (0.3 m treads) to a 1.2 m landing at 0.6 m, 4 risers down,
    1.2 m of floor, then a 0.4 m platform 2 m long; all 3 m wide. With `walls`, inside a 5.2 m
    wide hall: on the bare floor plane with a few boxes KISS-ICP cannot see motion along x."""
    def slab(x0: float, x1: float, top: float) -> Box:
        return Box(((x0 + x1) / 2, 0.0, top / 2), ((x1 - x0) / 2, 1.5, top / 2))

    boxes = [slab(2.0 + 0.3 * i, 2.3 + 0.3 * i, 0.15 * (i + 1)) for i in range(3)]
    boxes.append(slab(2.9, 4.1, 0.6))
    boxes += [slab(4.1 + 0.3 * i, 4.4 + 0.3 * i, 0.45 - 0.15 * i) for i in range(3)]
    boxes.append(slab(6.2, 8.2, 0.4))
    t = Terrain("stairs_platform", tuple(boxes))
    return hall(t) if walls else t


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q)) if len(a) else float("nan")


class TruthOdometry:
    """In place of KISS-ICP: the true sensor pose at each frame's end (relative to the first),
    so the same map and sampler run on exact poses; the difference to the KISS-ICP run is the
    odometry's share of the height error."""

    def __init__(self, bot: ScriptedRobot, period_s: float):
        self.bot, self.period = bot, period_s
        self.sensor = None  # the pipeline's SimulatedMid360, set after it is built
        self._done: list = []
        self._t_w_s0 = None
        self.dropped = self.failed = 0

    def submit(self, seq: int, points: np.ndarray) -> bool:
        from pimd.perception.geometry import inv_pose, pose

        now = self.bot.time
        t1 = math.floor(now / self.period + 1e-9) * self.period  # the frame that just completed ends here
        self.bot.set_time(t1)
        t_ws = pose(*self.sensor.pose())
        self.bot.set_time(now)
        if self._t_w_s0 is None:
            self._t_w_s0 = t_ws
        self._done.append((seq, inv_pose(self._t_w_s0) @ t_ws, 0.0))
        return True

    def poll(self) -> list:
        out, self._done = self._done, []
        return out

    def close(self) -> None:
        pass


def accuracy(fill: str, walls: bool = True, truth_poses: bool = False, joints: bool = True, seed: int = 1,
             start_x: float = 0.0, stand_s: float = PATH.stand_s) -> dict:
    robot = load_robot_config("h1")
    grid = PolicyContract.for_robot(robot, "pim").heights
    terrain = course(walls)
    path = dataclasses.replace(PATH, start_x=start_x, stand_s=stand_s)
    bot = ScriptedRobot(robot, terrain, path)
    cfg = PerceptionConfig(fill=FillConfig(rule=fill))
    map_s: list[float] = []
    fill_s: list[float] = []
    pipe = PerceptionPipeline.lockstep(robot, grid, bot, cfg, SimulatedMid360Config(range_noise_m=0.02, seed=seed))
    if truth_poses:
        pipe.core.odometry = TruthOdometry(bot, cfg.frame_period_s)
        pipe.core.odometry.sensor = pipe.sensor
    truth = GroundTruthHeights(terrain, grid, lambda: (bot.base_pos, bot.base_quat))
    errs, sample_s, edge_errs, truth_s = [], [], [], []
    jumps, valid, assumed, pose_errs = [], [], [], []
    world_from_map = stand_err = None
    t_end = path.stand_s + (path.goal_x - path.start_x) / path.speed + 1.0
    ticks = int(t_end / DT)
    for k in range(1, ticks + 1):
        bot.set_time(k * DT)
        if joints:
            pipe.set_joints(bot.joint_positions())
        mapped = pipe.core.counts["frames_mapped"]
        pipe.step()
        if pipe.core.counts["frames_mapped"] > mapped:
            map_s.append(pipe.core.t_map_update.values[-1])
            fill_s.append(pipe.core.t_fill.values[-1])
        t0 = time.perf_counter()
        h = pipe.sample()
        sample_s.append(time.perf_counter() - t0)
        if h.valid_fraction == 0.0 or not math.isfinite(h.age_s):
            continue
        snap = pipe.snapshot()
        if world_from_map is None:  # anchor the map frame on the truth at the first pose
            world_from_map = bot.base_pos - snap.p_mb
        t0 = time.perf_counter()
        g = truth.sample()
        truth_s.append(time.perf_counter() - t0)
        e = (h.z - h.base_z) - (g.z - g.base_z)
        if bot.time > path.stand_s:
            if stand_err is None:  # the base estimate's error after standing still
                stand_err = snap.p_mb + world_from_map - bot.base_pos
            errs.append(e)
            assumed.append(h.assumed_fraction)
            jumps.append(h.pose_jump_m)
            dt_s = min(max(bot.time - snap.pose_t, 0.0), cfg.sampler.max_extrapolation_s)  # as the sampler does
            pose_errs.append(snap.p_mb + snap.v_m * dt_s + world_from_map - bot.base_pos)
            valid.append(h.valid_fraction)
            pts = grid.points()
            yaw = math.atan2(2 * (bot.base_quat[0] * bot.base_quat[3]), 1 - 2 * bot.base_quat[3] ** 2)
            x = bot.base_pos[0] + math.cos(yaw) * pts[:, 0] - math.sin(yaw) * pts[:, 1]
            near_edge = np.abs(terrain.height(x + 0.03, 0 * x) - terrain.height(x - 0.03, 0 * x)) > 0.05
            edge_errs.append(e[near_edge])
    errs_a = np.abs(np.concatenate(errs))
    on_prior = np.asarray(assumed) > 0  # ticks whose heights still include the start-up prior's cells
    prior_errs = np.abs(np.concatenate([e for e, p in zip(errs, on_prior) if p])) if on_prior.any() else np.zeros(0)
    edge_a = np.abs(np.concatenate(edge_errs)) if edge_errs else np.zeros(0)
    st = pipe.stats()
    final_err = bot.base_pos - (pipe.snapshot().p_mb + world_from_map)
    return {
        "height_rmse_m": float(np.sqrt(np.mean(errs_a ** 2))),
        "height_p95_abs_err_m": pct(errs_a, 95),
        "height_max_abs_err_m": float(errs_a.max()),
        "edge_samples": int(len(edge_a)),
        "edge_rmse_m": float(np.sqrt(np.mean(edge_a ** 2))) if len(edge_a) else float("nan"),
        "samples_compared": int(len(errs_a)),
        "sample_p50_ms": pct(sample_s, 50) * 1e3,
        "sample_p99_ms": pct(sample_s, 99) * 1e3,
        "ground_truth_sample_p99_ms": pct(truth_s, 99) * 1e3,
        "map_update_p50_ms": pct(map_s, 50) * 1e3,
        "map_update_p99_ms": pct(map_s, 99) * 1e3,
        "fill_p50_ms": pct(fill_s, 50) * 1e3,
        "fill_p99_ms": pct(fill_s, 99) * 1e3,
        "odometry_inline_p50_ms": st["odometry"].get("p50_ms"),
        "odometry_drift_m": [round(float(v), 4) for v in final_err],
        "odometry_drift_standing_m": [round(float(v), 4) for v in stand_err],
        "path_length_m": path.goal_x - path.start_x,
        "start_x_m": path.start_x,
        "stand_s": path.stand_s,
        "ticks_on_prior": float(np.mean(on_prior)),
        "height_rmse_on_prior_m": float(np.sqrt(np.mean(prior_errs ** 2))) if len(prior_errs) else float("nan"),
        "height_max_abs_err_on_prior_m": float(prior_errs.max()) if len(prior_errs) else float("nan"),
        "pose_jump_max_m": float(np.max(jumps)),
        # the base position the sampler used vs the truth, while moving (x, y, z)
        "sampled_pose_rms_err_m": [round(float(v), 4) for v in np.sqrt(np.mean(np.square(pose_errs), axis=0))],
        "ticks_valid_below_half": float(np.mean(np.asarray(valid) < 0.5)),
        "valid_fraction_min": float(np.min(valid)),
        "frames_mapped": st["frames_mapped"],
        "drift_compensation_total_m": st["drift_compensation_total_m"],
        "foot_anchor_offset_m": st["foot_anchor_offset_m"],
        "foot_anchor_updates": st["foot_anchor_updates"],
        "face_shift_offset_m": st["face_shift_offset_m"],
    }


# --- wire run ---------------------------------------------------------------------------
def _sensor_process(ports: EmulatorPorts, seconds: float, ready, pin: bool) -> None:
    """The robot side: scripted robot + simulated Mid-360 sending SDK2 packets in real time,
    in 5 ms chunks (the real sensor sends a packet every ~0.5 ms). Niced: on the robot the
    sensor is its own hardware, not a process on the control computer."""
    os.nice(10)
    if pin and os.cpu_count() > 1:
        os.sched_setaffinity(0, (os.cpu_count() - 1,))
    robot = load_robot_config("h1")
    bot = ScriptedRobot(robot, course(), PATH)
    sim = SimulatedMid360(bot.model, bot.data, robot.lidar, SimulatedMid360Config(seed=2), t0_ns=time.monotonic_ns())
    tx = Mid360Emulator(ports)
    ready.set()
    t_start = time.monotonic()
    next_t = t_start
    while (now := time.monotonic()) < t_start + seconds:
        tx.poll_control()
        if now >= next_t:
            bot.set_time(now - t_start)
            tx.send(sim.advance(time.monotonic_ns()))
            next_t += 0.005
        time.sleep(max(0.0, min(0.005, next_t - time.monotonic())))
    tx.close()


async def _light_loop(seconds: float, pipe: PerceptionPipeline | None) -> list[float]:
    clock = RealtimeClock(DT)
    stamps = []
    for _ in range(int(seconds / DT)):
        if pipe is not None:
            pipe.sample()
        await clock.wait()
        stamps.append(time.monotonic())
    return list(np.diff(stamps[5:]) - DT)  # the first ticks include the loop's start


def wire(seconds: float, pin: bool) -> dict:
    robot = load_robot_config("h1")
    grid = PolicyContract.for_robot(robot, "pim").heights
    baseline = asyncio.run(_light_loop(min(5.0, seconds), None))
    ports = EmulatorPorts("127.0.0.1", 57000, 57100, 57300, 57400)
    ctx = mp.get_context("spawn")
    ready = ctx.Event()
    sensor = ctx.Process(target=_sensor_process, args=(ports, seconds + 8.0, ready, pin), daemon=True)
    sensor.start()
    ready.wait(20.0)
    dcfg = Mid360Config(discovery_addr=("127.0.0.1", ports.discovery), host_cmd_port=57101, host_point_port=57301,
                        host_imu_port=57401, host_push_port=57201)
    cpus = (os.cpu_count() - 1,) if pin and os.cpu_count() > 1 else ()
    sched = robot.scheduling
    robot = dataclasses.replace(robot, scheduling=dataclasses.replace(
        sched, perception=dataclasses.replace(sched.perception, cpus=cpus),
        odometry=dataclasses.replace(sched.odometry, cpus=cpus)))
    pipe = PerceptionPipeline.wire(robot, grid, PerceptionConfig(), dcfg)
    try:
        deadline = time.monotonic() + 20.0
        while pipe.stats().get("frames_mapped", 0) < 5 and time.monotonic() < deadline:
            time.sleep(0.1)
        jitter = asyncio.run(_light_loop(seconds, pipe))
        st = pipe.stats()
    finally:
        pipe.close()
        sensor.join(timeout=15.0)
        if sensor.is_alive():
            sensor.terminate()
    return {
        "tick_jitter_p99_ms": pct(np.abs(jitter), 99) * 1e3,
        "tick_jitter_baseline_p99_ms": pct(np.abs(baseline), 99) * 1e3,
        "end_to_end_p95_ms": st.get("end_to_end", {}).get("p95_ms"),
        "end_to_end_p50_ms": st.get("end_to_end", {}).get("p50_ms"),
        "odometry_process_p50_ms": st.get("odometry", {}).get("p50_ms"),
        "wire_map_update_p99_ms": st.get("map_update", {}).get("p99_ms"),
        "wire_frames_mapped": st.get("frames_mapped"),
        "wire_frames_dropped": st.get("frames_dropped"),
        "wire_point_lost": st.get("driver", {}).get("point_lost"),
        "wire_bad_packets": st.get("driver", {}).get("bad_packets"),
    }


def reference_ms() -> float:
    """A fixed numpy workload of the map update's kind (20k points: bincount, sort), median
    ms: how fast this machine is right now (it is shared)."""
    rng = np.random.default_rng(0)
    z, cell = rng.normal(size=20000), rng.integers(0, 10000, 20000)
    ts = []
    for _ in range(50):
        t0 = time.perf_counter()
        np.bincount(cell, z, 10000)
        np.sort(z)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e3


def main() -> None:
    ap = OneLineParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds-wire", type=float, default=12.0)
    ap.add_argument("--fill", default="min", choices=("nearest", "min", "max"))
    ap.add_argument("--skip-wire", action="store_true")
    ap.add_argument("--bare", action="store_true", help="accuracy on the course without the hall's walls")
    ap.add_argument("--no-pin", action="store_true", help="wire run: do not keep perception (and the emulated sensor) "
                    "off the first CPU")
    ap.add_argument("--truth-poses", action="store_true", help="accuracy with the true sensor poses in place of "
                    "KISS-ICP: the map's own share of the error")
    ap.add_argument("--no-joints", action="store_true", help="accuracy without the measured joint positions "
                    "(no foot anchor: the sensor at the default pose)")
    ap.add_argument("--seeds", type=int, default=1, help="accuracy also with sensor seeds 2..N (range noise, scan "
                    "pattern): KISS-ICP's error varies with them; height_rmse_m stays seed 1's")
    ap.add_argument("--start-x", type=float, default=0.0, help="accuracy: start this far along the course (m; the first "
                    "riser is at 2)")
    ap.add_argument("--stand-s", type=float, default=PATH.stand_s, help="accuracy: stand this long before walking (s)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds: must be at least 1, got {args.seeds}")
    if not -4.0 <= args.start_x <= PATH.goal_x - 1.0:  # inside the hall (its end wall is at x = -5), 1 m to walk
        ap.error(f"--start-x: must be within -4 and {PATH.goal_x - 1.0:g} m, got {args.start_x:g}")
    if not 0.0 <= args.stand_s <= 600.0:
        ap.error(f"--stand-s: must be within 0 and 600 s, got {args.stand_s:g}")
    load = os.getloadavg()[0]
    ref = reference_ms()
    print(f"machine: load average {load:.2f} on {os.cpu_count()} cores; reference workload {ref:.3f} ms")
    opts = dict(walls=not args.bare, truth_poses=args.truth_poses, joints=not args.no_joints, start_x=args.start_x,
                stand_s=args.stand_s)
    out = accuracy(args.fill, **opts)
    out.update(load_average=load, reference_workload_ms=ref)
    print(f"accuracy ({out['samples_compared']} samples, {out['frames_mapped']} frames, fill={args.fill}, "
          f"poses: {'true' if args.truth_poses else 'KISS-ICP'}): "
          f"RMSE {out['height_rmse_m'] * 100:.2f} cm (target <= 2), p95 |err| {out['height_p95_abs_err_m'] * 100:.2f} cm "
          f"(target <= 5), max {out['height_max_abs_err_m'] * 100:.1f} cm; at stair edges ({out['edge_samples']} "
          f"samples) RMSE {out['edge_rmse_m'] * 100:.2f} cm")
    print(f"odometry drift after standing {out['stand_s']} s: {out['odometry_drift_standing_m']} m, after the "
          f"{out['path_length_m']} m walk: {out['odometry_drift_m']} m (x, y, z); "
          f"map drift compensation applied {out['drift_compensation_total_m']} m; foot anchor offset "
          f"{out['foot_anchor_offset_m']} m ({out['foot_anchor_updates']} updates); largest pose jump "
          f"{out['pose_jump_max_m']:.3f} m; ticks with valid_fraction < 0.5: {out['ticks_valid_below_half']:.1%} (lowest "
          f"{out['valid_fraction_min']:.2f}); "
          f"sampled base position RMS error {out['sampled_pose_rms_err_m']} m (x, y, z)")
    print(f"start-up footprint prior (flat ground assumed where the LiDAR cannot see) in the heights on "
          f"{out['ticks_on_prior']:.1%} of the ticks from x = {out['start_x_m']} m: RMSE there "
          f"{out['height_rmse_on_prior_m'] * 100:.2f} cm, max {out['height_max_abs_err_on_prior_m'] * 100:.1f} cm")
    print(f"map update p50 {out['map_update_p50_ms']:.3f} ms, p99 {out['map_update_p99_ms']:.3f} ms (target <= 5); "
          f"hole fill + edges p50 {out['fill_p50_ms']:.3f} ms, p99 {out['fill_p99_ms']:.3f} ms; sampling p50 {out['sample_p50_ms']:.4f} ms, "
          f"p99 {out['sample_p99_ms']:.4f} ms (target <= 0.1; ground-truth source p99 {out['ground_truth_sample_p99_ms']:.4f} ms); "
          f"KISS-ICP inline p50 {out['odometry_inline_p50_ms']} ms")
    if args.seeds > 1:
        runs = [out] + [accuracy(args.fill, seed=s, **opts) for s in range(2, args.seeds + 1)]
        rmse = [r["height_rmse_m"] for r in runs]
        out.update(height_rmse_seeds_m=rmse, height_p95_abs_err_seeds_m=[r["height_p95_abs_err_m"] for r in runs])
        print(f"sensor seeds 1..{args.seeds}: RMSE " + " / ".join(f"{v * 100:.2f}" for v in rmse)
              + f" cm; mean {np.mean(rmse) * 100:.2f}, worst {max(rmse) * 100:.2f}; p95 |err| worst "
              f"{max(out['height_p95_abs_err_seeds_m']) * 100:.2f} cm")
    if not args.skip_wire:
        w = wire(args.seconds_wire, pin=not args.no_pin)
        out.update(w)
        print(f"wire: end-to-end frame -> heights p50 {w['end_to_end_p50_ms']} ms, p95 {w['end_to_end_p95_ms']} ms "
              f"(target <= 60; KISS-ICP process p50 {w['odometry_process_p50_ms']} ms); frames mapped "
              f"{w['wire_frames_mapped']}, dropped {w['wire_frames_dropped']}, packets lost {w['wire_point_lost']}")
        print(f"control tick jitter p99 {w['tick_jitter_p99_ms']:.3f} ms with perception (target <= 1), "
              f"baseline without {w['tick_jitter_baseline_p99_ms']:.3f} ms")
    if args.json:
        keys = ("map_update_p50_ms", "map_update_p99_ms", "sample_p99_ms", "end_to_end_p95_ms", "height_rmse_m",
                "height_p95_abs_err_m", "tick_jitter_p99_ms")
        print(json.dumps({**{k: out.get(k) for k in keys}, **{k: v for k, v in out.items() if k not in keys}}))


if __name__ == "__main__":
    main()
