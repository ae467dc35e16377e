"""The perception pipeline beside the control loop: Mid-360 frames and IMU -> KISS-ICP
odometry (gravity aligned) -> elevation map -> hole filling -> a snapshot that the loop's
height source samples at tick time (`sample() -> HeightSample`, the same interface as
GroundTruthHeights).

Two faces, as for the robot emulator:
- `PerceptionPipeline.wire(...)`: a worker process owns the Mid-360 driver (UDP), the map and
  the hole filling, with KISS-ICP in a process of its own; it publishes into shared memory.
  The control process only reads that memory in `sample()`: it never waits on perception.
- `PerceptionPipeline.lockstep(...)`: a simulated Mid-360 on an in-process Emulator, all
  stages run in `step()`, which the lockstep clock calls after each physics tick (outside
  the control tick): deterministic and faster than real time.
"""
from __future__ import annotations

import dataclasses

import json
import logging
import math
import multiprocessing as mp
import os
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from pimd.contract import HeightGrid
from pimd.errors import ConfigError
from pimd.heights import HeightSample
from pimd.perception.elevation_map import ElevationMap, ElevationMapConfig
from pimd.perception.foot_anchor import FootAnchor, FootAnchorConfig
from pimd.perception.frames import FrameAssembler, ImuSample, LidarFrame
from pimd.perception.map_kernels import translate
from pimd.perception.mid360 import Mid360Config, Mid360Driver
from pimd.perception.mount import MountKinematics
from pimd.perception.odometry import (InlineOdometry, OdometryConfig, OdometryProcess, PoseTracker, PositionFilter,
                                     deskew)
from pimd.perception.sampler import (FillConfig, HeightSampler, SamplerConfig, edge_split, fill_holes, fill_window,
                                     raster_capacity, rasterize)
from pimd.perception.simulated_mid360 import SimulatedMid360, SimulatedMid360Config
from pimd.perception.snapshot import MapSnapshot, SharedSnapshot, SharedText, SharedVector
from pimd.robot_config import RobotConfig
from pimd.scheduling import LoopScheduling, apply

log = logging.getLogger("pimd.perception")
WORKER_CHECK_SAMPLES = 25  # the wire face looks at its worker process every this many samples (0.5 s)


@dataclass(frozen=True)
class PerceptionConfig:
    map: ElevationMapConfig = field(default_factory=ElevationMapConfig)
    fill: FillConfig = field(default_factory=FillConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    foot_anchor: FootAnchorConfig = field(default_factory=FootAnchorConfig)
    frame_period_s: float = 0.1
    min_frame_points: int = 500  # fewer points: the frame is skipped (counted as empty)
    max_pending_frames: int = 4
    # Footprint prior: the LiDAR cannot see the ground under a standing robot, so the first
    # mapped frames seed the cells around the base (unseen ones only) with the ground the feet
    # stand on: the soles' height (forward kinematics of the measured joints; before any arrive,
    # base z - standing height). Several frames, because the first pose estimates are
    # the roughest. Measurements replace it; time variance retires it. Until then its cells are
    # `assumed` (the sample's assumed_fraction): nothing has checked that the ground there is flat.
    standing_height_m: float | None = None  # None: no prior (set from the robot config by the faces)
    footprint_half_m: tuple[float, float] = (0.7, 0.5)
    footprint_variance: float = 0.002
    footprint_frames: int = 10
    # horizontal drift compensation at stair risers: the pose (for fusing and sampling) is moved
    # by this fraction of each frame's face offset from the map (0: off). Elevation mapping
    # compensates z only; here x drift is what moves stair edges under the sampled points.
    # 0.6: over five sensor seeds of the stairs benchmark the height RMSE is 1.93 cm at 0.3, 1.90 at
    # 0.6 (0.45-0.8 alike; worst seed 2.01 -> 1.98), 2.15 at 0
    face_shift_gain: float = 0.6


def base_from_sensor(robot: RobotConfig) -> np.ndarray:
    """The LiDAR pose in the base frame (4x4) with the joints at the default pose."""
    return MountKinematics(robot).base_from_sensor()


class Percentiles:
    """The last `n` values of a timing, for p50 / p95 / p99 in stats."""

    def __init__(self, n: int = 2000):
        self.values: deque[float] = deque(maxlen=n)

    def add(self, v: float) -> None:
        self.values.append(v)

    def summary(self) -> dict:
        if not self.values:
            return {"n": 0}
        a = np.fromiter(self.values, dtype=float)
        return {"n": len(a), "p50_ms": round(float(np.percentile(a, 50)) * 1e3, 3),
                "p95_ms": round(float(np.percentile(a, 95)) * 1e3, 3), "p99_ms": round(float(np.percentile(a, 99)) * 1e3, 3)}


class PerceptionCore:
    """Frames, IMU samples and measured joint positions in, snapshots out. Odometry is
    InlineOdometry or OdometryProcess (same submit/poll interface). Times are ns on one clock
    (host monotonic on the wire, emulator time in lockstep). Until joint positions arrive the
    sensor is taken at the default pose."""

    def __init__(self, cfg: PerceptionConfig, mount: MountKinematics, odometry):
        self.cfg = cfg
        o = cfg.odometry
        self.mount = mount
        self.tracker = PoseTracker(mount.base_from_sensor(), o.gravity_samples,
                                   position=PositionFilter(o.position_std, o.acc_std), gravity_max_rate=o.gravity_max_rate,
                                   rotation_gain=o.rotation_gain)
        self.map = ElevationMap(cfg.map)
        self.anchor = FootAnchor(cfg.foot_anchor)
        self.soles_b: np.ndarray | None = None  # the soles in the base frame, from measured joints only
        self.xy_offset = np.zeros(2)  # horizontal drift compensation, added to the odometry's positions
        self.odometry = odometry
        self.snapshot = MapSnapshot.empty(self.map.n, self.map.res)
        self.pending: dict[int, tuple[int, np.ndarray, float]] = {}
        self.counts = {"frames": 0, "frames_mapped": 0, "frames_before_gravity": 0, "frames_empty": 0,
                       "frames_dropped": 0, "nonfinite_points": 0, "outlier_cells": 0, "face_points": 0,
                       "joint_updates": 0, "bad_joints": 0}
        # timings over the last 100 frames (10 s): what the pipeline does now, not at its start
        self.t_map_update = Percentiles(100)
        self.t_fill = Percentiles(100)
        self.t_odometry = Percentiles(100)
        self.t_end_to_end = Percentiles(100)
        # each LiDAR position's distance from the IMU-propagated prediction (m), last 100 frames:
        # an odometry jump shows here whole, while the base pose (and pose_jump_m) takes it in
        # over a second (a 0.5 m jump moved the base at most 9 cm a tick)
        self.innovations: deque[float] = deque(maxlen=100)

    def on_imu(self, s: ImuSample) -> None:
        self.tracker.on_imu(s)

    def set_joints(self, q: np.ndarray) -> None:
        """Measured joint positions (robot config order): the sensor's pose on the base from now."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.mount.n_joints,) or not np.isfinite(q).all():
            self.counts["bad_joints"] += 1
            return
        self.tracker.set_extrinsic(self.mount.base_from_sensor(q))
        self.soles_b = self.mount.soles()
        self.counts["joint_updates"] += 1

    def on_frame(self, f: LidarFrame, ready_wall: float) -> None:
        """A complete frame; `ready_wall` is when it was complete (time.monotonic())."""
        self.counts["frames"] += 1
        if not self.tracker.aligner.done:
            self.counts["frames_before_gravity"] += 1
            return
        finite = np.isfinite(f.points).all(axis=1)
        if not finite.all():
            self.counts["nonfinite_points"] += int(len(finite) - np.count_nonzero(finite))
        pts, ts = f.points[finite], f.t_ns[finite]
        if len(pts) < self.cfg.min_frame_points:
            self.counts["frames_empty"] += 1
            return
        pts = deskew(pts, ts, f.t1_ns, self.tracker.rotation_to(ts, f.t1_ns), self.tracker.velocity_sensor())
        if len(self.pending) >= self.cfg.max_pending_frames or not self.odometry.submit(f.seq, pts):
            self.counts["frames_dropped"] += 1
            return
        self.pending[f.seq] = (f.t1_ns, pts, ready_wall)

    def poll(self) -> bool:
        """Fold in finished registrations; True when the map (and snapshot) changed."""
        changed = False
        for seq, t_s0_s, took in self.odometry.poll():
            item = self.pending.pop(seq, None)
            if item is None or t_s0_s is None:
                continue
            t1_ns, pts, ready_wall = item
            self.t_odometry.add(took)
            self.tracker.on_lidar(t1_ns, t_s0_s)
            self.innovations.append(self.tracker.position.innovation_m)
            self._map(t1_ns, pts, self.tracker.lidar[1])
            self.t_end_to_end.add(time.monotonic() - ready_wall)
            changed = True
        self._pose()
        return changed

    def _map(self, t1_ns: int, pts_s: np.ndarray, t_ms: np.ndarray) -> None:
        t0 = time.perf_counter()
        est = self.tracker.estimate()
        shift = np.array([self.xy_offset[0], self.xy_offset[1], 0.0])
        est.p_mb = est.p_mb + shift
        pts_m = pts_s @ t_ms[:3, :3].T
        translate(pts_m, t_ms[:3, 3] + shift)  # in place: numpy's 3-wide broadcast add cost as much as the product
        self.map.move_to(est.p_mb[:2])
        if self.counts["frames_mapped"] < self.cfg.footprint_frames and self.cfg.standing_height_m is not None:
            half = np.asarray(self.cfg.footprint_half_m)
            ground = (float(est.p_mb[2]) - self.cfg.standing_height_m if self.soles_b is None
                      else float(np.mean(est.p_mb[2] + self.soles_b @ est.r_mb[2])))
            self.map.seed(est.p_mb[:2] - half, est.p_mb[:2] + half, ground, self.cfg.footprint_variance, t1_ns * 1e-9)
        st = self.map.update(pts_m, t_ms[:3, 3] + shift, t1_ns * 1e-9)
        self.xy_offset -= self.cfg.face_shift_gain * st.shift_xy
        if self.soles_b is not None:
            self.anchor.update(self.map, est.p_mb, est.r_mb, self.soles_b)
        t1 = time.perf_counter()
        self.counts["frames_mapped"] += 1
        self.counts["outlier_cells"] += st.outlier_cells
        self.counts["face_points"] += st.face_points
        centre = tuple(int(v) for v in self.map.cell_of(est.p_mb[:2]))
        s = self.snapshot
        s.elevation, s.supported = fill_holes(self.map.elevation, self.map.valid, centre, self.cfg.fill, self.map.res)
        s.measured = self.map.valid.copy()
        s.assumed = self.map.assumed
        face, fx, fy = self.map.faces()
        s.edge_nx, s.edge_ny, s.edge_d, s.edge_hi, s.edge_lo = edge_split(s.elevation, face & s.measured, fx, fy)
        bounds = np.where(s.measured, self.map.bounds, np.nan).astype(np.float32)
        s.bound_u0, s.bound_u1, s.bound_v0, s.bound_v1 = bounds
        s.origin = self.map.origin.astype(float)
        s.map_t = t1_ns * 1e-9
        s.frames += 1
        s.raster = rasterize(s, self.cfg.fill, fill_window(s.elevation.shape, centre, self.cfg.fill, self.map.res))
        self.t_map_update.add(t1 - t0)
        self.t_fill.add(time.perf_counter() - t1)

    def _pose(self) -> None:
        est = self.tracker.estimate()
        if est is None:
            return
        s = self.snapshot
        # the base z the heights are sampled against: tied to the map under the feet
        p_mb = est.p_mb + (self.xy_offset[0], self.xy_offset[1], self.anchor.offset_m)
        s.pose_t, s.r_mb, s.p_mb, s.omega_b, s.v_m = est.t_ns * 1e-9, est.r_mb, p_mb, est.omega_b, est.v_m

    def stats(self) -> dict:
        return {**self.counts, "map_update": self.t_map_update.summary(), "fill": self.t_fill.summary(),
                "odometry": self.t_odometry.summary(), "end_to_end": self.t_end_to_end.summary(),
                "odometry_dropped": self.odometry.dropped, "odometry_failed": self.odometry.failed,
                "odometry_innovation_max_m": round(max(self.innovations, default=0.0), 4),
                "drift_compensation_total_m": round(self.map.drift_total_m, 4),
                "foot_anchor_offset_m": round(self.anchor.offset_m, 4), "foot_anchor_updates": self.anchor.updates,
                "face_shift_offset_m": [round(float(v), 4) for v in self.xy_offset]}


def _worker_main(cfg: PerceptionConfig, driver_cfg: Mid360Config, robot: RobotConfig, joint_names: tuple[str, ...],
                 n: int, shm_name: str, stats_name: str, joints_name: str, stop, loop: LoopScheduling) -> None:
    """The wire face's perception process: driver, map and publishing."""
    from multiprocessing.connection import wait

    shared = SharedSnapshot(n, raster_capacity(n, cfg.fill, cfg.map.resolution_m), name=shm_name)
    stats_out = SharedText(name=stats_name)
    joints = SharedVector(len(joint_names), name=joints_name)
    driver = Mid360Driver(driver_cfg)
    odometry = OdometryProcess(cfg.odometry, robot.scheduling.odometry, loop)
    core = PerceptionCore(cfg, MountKinematics(robot, joint_names), odometry)
    next_stats, joints_seq = 0.0, 0
    parent = os.getppid()
    try:
        while not stop.is_set() and os.getppid() == parent:
            now = time.monotonic()
            connected = driver.keep_connected(now)
            wait([driver.point, driver.imu, odometry.conn], timeout=0.02)
            frames, imu = driver.receive()
            got = joints.read(joints_seq)
            if got is not None:
                joints_seq, q = got
                core.set_joints(q)
            for s in imu:
                core.on_imu(s)
            for f in frames:
                core.on_frame(f, f.t1_ns * 1e-9)
            if core.poll():
                shared.write_map(core.snapshot)
            elif imu:
                shared.write_pose(core.snapshot)
            if now >= next_stats:
                next_stats = now + 0.2
                stats_out.write(json.dumps({**core.stats(), "driver": driver.stats.as_dict(),
                                            "odometry_scheduling": odometry.scheduling,
                                            "connected": connected, "sensor_stale": driver.stale(now),
                                            "torn_reads": shared.torn_reads}))
    finally:
        odometry.close()
        driver.close()
        shared.close()
        stats_out.close()
        joints.close()


def _with_robot(cfg: PerceptionConfig, robot: RobotConfig) -> PerceptionConfig:
    if cfg.standing_height_m is None:
        return dataclasses.replace(cfg, standing_height_m=robot.nominal_base_height)
    return cfg


class PerceptionPipeline:
    """The control loop's height source when the robot has a LiDAR. Build with `wire()` or
    `lockstep()`; `sample()` is cheap and never blocks; `close()` when done."""

    def __init__(self, grid: HeightGrid, cfg: PerceptionConfig, now: Callable[[], float]):
        self.grid = grid
        self.cfg = cfg
        self.now = now
        self.sampler = HeightSampler(grid, cfg.sampler, cfg.fill)
        self.last: HeightSample | None = None
        self._last_now = 0.0  # the `now` self.last was sampled for
        self.samples = 0
        # lockstep face
        self.core: PerceptionCore | None = None
        self.sensor: SimulatedMid360 | None = None
        self.assembler: FrameAssembler | None = None
        self._emu = None
        # wire face
        self._shared: SharedSnapshot | None = None
        self._stats: SharedText | None = None
        self._joints: SharedVector | None = None
        self._proc = None
        self._stop = None
        self._worker_gone = False  # its exit logged once
        self.scheduling: str | None = None  # the worker process's, as set (pimd.scheduling)

    # --- faces ----------------------------------------------------------------------
    @classmethod
    def lockstep(cls, robot: RobotConfig, grid: HeightGrid, emulator, cfg: PerceptionConfig | None = None,
                 sensor_cfg: SimulatedMid360Config | None = None,
                 joint_names: tuple[str, ...] | None = None) -> "PerceptionPipeline":
        """Simulated Mid-360 on `emulator` (pimd.drivers.emulator.Emulator or anything with
        .model, .data and .time); call step() after each emulator tick. `joint_names`: the
        order of set_joints() values (the driver's; default the robot config's)."""
        cfg = _with_robot(cfg or PerceptionConfig(), robot)
        p = cls(grid, cfg, lambda: emulator.time)
        p._emu = emulator
        p.sensor = SimulatedMid360(emulator.model, emulator.data, robot.lidar, sensor_cfg, t0_ns=_ns(emulator.time))
        p.assembler = FrameAssembler(int(cfg.frame_period_s * 1e9))
        p.core = PerceptionCore(cfg, MountKinematics(robot, joint_names), InlineOdometry(cfg.odometry))
        return p

    @classmethod
    def wire(cls, robot: RobotConfig, grid: HeightGrid, cfg: PerceptionConfig | None = None,
             driver_cfg: Mid360Config | None = None, joint_names: tuple[str, ...] | None = None) -> "PerceptionPipeline":
        """Start the perception process against a Mid-360 (real, or the wire emulator).
        `joint_names`: the order of set_joints() values (the driver's; default the robot config's)."""
        joint_names = tuple(joint_names) if joint_names is not None else robot.joint_names
        MountKinematics(robot, joint_names)  # bad names fail here, not in the worker
        cfg = _with_robot(cfg or PerceptionConfig(), robot)
        driver_cfg = driver_cfg or Mid360Config(frame_period_s=cfg.frame_period_s)
        p = cls(grid, cfg, time.monotonic)
        loop = LoopScheduling.current()  # this thread's: the control loop's
        n = cfg.map.cells
        p._shared = SharedSnapshot(n, raster_capacity(n, cfg.fill, cfg.map.resolution_m), create=True)
        p._stats = SharedText(create=True)
        p._joints = SharedVector(len(joint_names), create=True)
        ctx = mp.get_context("spawn")
        p._stop = ctx.Event()
        # not a daemon: it has a child of its own (KISS-ICP); it exits when its parent does
        p._proc = ctx.Process(target=_worker_main, name="pimd-perception",
                              args=(cfg, driver_cfg, robot, joint_names, n, p._shared.name, p._stats.name,
                                    p._joints.name, p._stop, loop))
        p._proc.start()
        # set from here, at once: the unit started it SCHED_OTHER, and its imports (seconds of CPU) would
        # compete as equals with anything else on the computer
        p.scheduling = apply(robot.scheduling.perception, "perception process", loop, (p._proc.pid,))
        return p

    # --- running ----------------------------------------------------------------------
    def step(self) -> None:
        """Lockstep face: scan the emulator's current state and run every stage."""
        if self.core is None:
            raise RuntimeError("step() is for the lockstep face; the wire face runs by itself")
        scan = self.sensor.advance(_ns(self._emu.time))
        for s in scan.imu:
            self.core.on_imu(s)
        wall = time.monotonic()
        for f in self.assembler.add(scan.xyz, scan.t_ns):
            self.core.on_frame(f, wall)
        self.core.poll()

    def set_joints(self, q: np.ndarray) -> None:
        """The measured joint positions (robot config order), each tick: the LiDAR's mount
        moves with them (GR-1's head and waist, H1's torso). Never blocks."""
        if self.core is not None:
            self.core.set_joints(q)
        elif self._joints is not None:
            self._joints.write(q)

    def snapshot(self) -> MapSnapshot | None:
        """The current snapshot (wire face: views into shared memory, for inspection)."""
        if self.core is not None:
            return self.core.snapshot
        return self._shared.view() if self._shared is not None else None

    def sample(self) -> HeightSample:
        """The 96 heights for the base pose now. Never blocks, never raises on bad data: an
        unusable map shows as a large age_s and a low valid_fraction."""
        now = self.now()
        if self.core is not None:
            h = self.sampler.sample(self.core.snapshot, now)
        elif self._shared is not None:
            h = None
            ref = self.sampler.jump_ref
            for _ in range(3):  # sampled in place; redone if the worker wrote meanwhile
                seq = self._shared.seq()
                got = self.sampler.sample(self._shared.view(), now)
                if self._shared.consistent(seq):
                    h = got
                    break
                self.sampler.jump_ref = ref  # a torn pose is no reference for the next one's jump
            if h is None:  # the worker kept writing (or died in a write): the previous heights, aged to now
                h = (dataclasses.replace(self.last, age_s=self.last.age_s + (now - self._last_now), pose_jump_m=0.0)
                     if self.last is not None else self.sampler.sample(None, now))
            if self.samples % WORKER_CHECK_SAMPLES == 0 and not self._worker_gone and not self._proc.is_alive():
                self._worker_gone = True  # the heights age from here: perception_stale says what that does
                log.error("perception worker (pid %s) exited with code %s: no new terrain heights",
                          self._proc.pid, self._proc.exitcode)
        else:
            h = self.sampler.sample(None, now)
        self.last, self._last_now = h, now
        self.samples += 1
        return h

    def stats(self) -> dict:
        out: dict = {"source": "perception", "samples": self.samples}
        if self.core is not None:
            out.update(self.core.stats())
            out["assembler_empty_frames"] = self.assembler.empty_frames
        elif self._stats is not None:
            text = self._stats.read()
            out.update(json.loads(text) if text else {})
            out["worker_alive"] = self._proc.is_alive()
            out["scheduling"] = self.scheduling
        if self.last is not None:
            out["age_s"] = round(self.last.age_s, 4) if math.isfinite(self.last.age_s) else None
            out["valid_fraction"] = round(self.last.valid_fraction, 3)
            out["assumed_fraction"] = round(self.last.assumed_fraction, 3)
        return out

    def close(self) -> None:
        if self._proc is not None:
            self._stop.set()
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=2.0)
            self._proc = None
        if self._shared is not None:
            self._shared.close(unlink=True)
            self._stats.close(unlink=True)
            self._joints.close(unlink=True)
            self._shared = self._stats = self._joints = None

    def __enter__(self) -> "PerceptionPipeline":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ns(t_s: float) -> int:
    return int(round(t_s * 1e9))
