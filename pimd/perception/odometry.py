"""LiDAR odometry with KISS-ICP, gravity-aligned, and the base pose between LiDAR poses.

Frames: S0 is the sensor frame at the first registered scan (KISS-ICP's origin); the map frame
M has the same origin, rotated once at start so that its z axis is opposite to the averaged
accelerometer (gravity). KISS-ICP holds the GIL while it registers, so beside a control loop it
runs in its own process (`OdometryProcess`, a bounded pipe); `InlineOdometry` runs it in the
calling thread (lockstep emulation, tests). The `PoseTracker` keeps the latest LiDAR pose and
propagates it to later times with the IMU gyro (rotation) and the LiDAR velocity (position)."""
from __future__ import annotations

import logging
import multiprocessing as mp
import struct
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from pimd.perception.frames import ImuSample
from pimd.perception.geometry import gravity_frame, inv_pose, pose, so3_exp, so3_log
from pimd.perception.livox import G
from pimd.scheduling import LoopScheduling, SchedulingConfig, TaskScheduling, apply

log = logging.getLogger("pimd.perception.odometry")


@dataclass(frozen=True)
class OdometryConfig:
    voxel_size: float = 0.5  # m (KISS-ICP: the file loader would use max_range / 100)
    max_range: float = 12.0  # m: farther returns (a hall's far wall) made KISS-ICP drift in z while standing
    min_range: float = 0.3
    max_points_per_voxel: int = 5  # few: the correspondence search dominates the time
    # ICP starts from the constant-velocity guess. 15 rather than 10: over five sensor seeds of the stairs
    # benchmark the height RMSE falls from a mean of 2.36 to 2.16 cm (worst 2.89 -> 2.26), for +3.5 ms a frame
    max_num_iterations: int = 15
    convergence_criterion: float = 1e-4
    max_num_threads: int = 1  # leave the other core to the control loop
    initial_threshold: float = 0.5  # m; KISS-ICP's 2.0 keeps ICP slow and loose while the robot stands
    min_motion_th: float = 0.05
    fixed_threshold: float | None = None
    gravity_samples: int = 100  # accelerometer samples averaged at start (0.5 s at 200 Hz)
    gravity_max_rate: float = 0.5  # rad/s: the averaged window has no faster turning
    max_in_flight: int = 1  # frames at the odometry process; a frame that finds it busy is dropped (fresh beats complete)
    position_std: tuple[float, float, float] = (0.05, 0.05, 0.04)  # m, KISS-ICP position per frame, x y z (map)
    acc_std: float = 0.5  # m/s^2, the position filter's acceleration noise
    # the sensor attitude: gyro-propagated between LiDAR poses, pulled toward each by this
    # fraction (1: KISS-ICP's as it is). KISS-ICP's attitude jitters by several mrad frame to
    # frame (roll, pitch), which tilts the map's far cells by centimetres and moves the base
    # (0.7 m under the sensor) sideways; the gyro does not jitter.
    rotation_gain: float = 0.05  # 10 Hz: a time constant of 2 s (a gyro bias left after alignment of 1 mrad/s: 2 mrad)


def make_kiss(cfg: OdometryConfig):
    from kiss_icp.config import KISSConfig
    from kiss_icp.kiss_icp import KissICP

    kc = KISSConfig()
    kc.data.max_range, kc.data.min_range, kc.data.deskew = cfg.max_range, cfg.min_range, False
    kc.mapping.voxel_size, kc.mapping.max_points_per_voxel = cfg.voxel_size, cfg.max_points_per_voxel
    kc.registration.max_num_iterations = cfg.max_num_iterations
    kc.registration.convergence_criterion = cfg.convergence_criterion
    kc.registration.max_num_threads = cfg.max_num_threads
    kc.adaptive_threshold.initial_threshold = cfg.initial_threshold
    kc.adaptive_threshold.min_motion_th = cfg.min_motion_th
    kc.adaptive_threshold.fixed_threshold = cfg.fixed_threshold
    return KissICP(kc)


_NO_STAMPS = np.zeros(0)


def register(kiss, points: np.ndarray) -> np.ndarray:
    """Register one (already deskewed) frame; the pose of the sensor in S0 (4x4)."""
    kiss.register_frame(np.ascontiguousarray(points, dtype=np.float64), _NO_STAMPS)
    return np.array(kiss.last_pose, dtype=np.float64)


def deskew(points: np.ndarray, t_ns: np.ndarray, t_ref_ns: int, theta: np.ndarray, vel: np.ndarray) -> np.ndarray:
    """Points moved to the sensor frame at t_ref: `theta` (n, 3) is each point's rotation from
    its time to t_ref (integrated gyro, sensor frame), `vel` the sensor velocity (sensor
    frame, constant over the frame); first order in the rotation (a few mrad per frame)."""
    dt = ((t_ns - t_ref_ns) * 1e-9)[:, None]
    return points - np.cross(theta, points) + vel * dt


class InlineOdometry:
    """KISS-ICP in the calling thread: submit() registers at once; poll() hands the result."""

    def __init__(self, cfg: OdometryConfig):
        self.kiss = make_kiss(cfg)
        self._done: list[tuple[int, np.ndarray, float]] = []
        self.dropped = 0
        self.failed = 0

    def submit(self, seq: int, points: np.ndarray) -> bool:
        t0 = time.perf_counter()
        try:
            t = register(self.kiss, points)
        except (RuntimeError, ValueError) as e:
            self.failed += 1
            log.warning("odometry: frame %d not registered: %s", seq, e)
            return False
        self._done.append((seq, t, time.perf_counter() - t0))
        return True

    def poll(self) -> list[tuple[int, np.ndarray, float]]:
        out, self._done = self._done, []
        return out

    def close(self) -> None:
        pass


_REQ = struct.Struct("<qI")  # seq, n points
_RES = struct.Struct("<qd16d")  # seq, compute seconds (negative: failed), 4x4 pose


def _odometry_main(conn, cfg: OdometryConfig) -> None:
    kiss = make_kiss(cfg)
    while True:
        try:
            buf = conn.recv_bytes()
        except (EOFError, OSError):
            return
        if not buf:
            return
        seq, n = _REQ.unpack_from(buf)
        pts = np.frombuffer(buf, dtype=np.float64, offset=_REQ.size, count=3 * n).reshape(n, 3).copy()
        t0 = time.perf_counter()
        try:
            t = register(kiss, pts)
            took = time.perf_counter() - t0
        except (RuntimeError, ValueError, TypeError) as e:
            log.warning("odometry: frame %d not registered: %s", seq, e)
            t, took = np.eye(4), -1.0
        try:
            conn.send_bytes(_RES.pack(seq, took, *t.ravel()))
        except (BrokenPipeError, OSError):
            return


class OdometryProcess:
    """KISS-ICP in a child process; at most `max_in_flight` frames queued, the rest dropped. `sched`:
    its scheduling, below `loop`'s (pimd.scheduling; by default: the calling thread's)."""

    def __init__(self, cfg: OdometryConfig, sched: TaskScheduling | None = None, loop: LoopScheduling | None = None):
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_odometry_main, args=(child, cfg), name="pimd-odometry", daemon=True)
        self.proc.start()
        # at once, from here: its imports would run at whatever it inherited
        self.scheduling = apply(sched or SchedulingConfig().odometry, "odometry process", loop or LoopScheduling.current(),
                                (self.proc.pid,))
        child.close()
        self.max_in_flight = cfg.max_in_flight
        self.in_flight = 0
        self.dropped = 0
        self.failed = 0

    def submit(self, seq: int, points: np.ndarray) -> bool:
        if self.in_flight >= self.max_in_flight or not self.proc.is_alive():
            self.dropped += 1
            return False
        pts = np.ascontiguousarray(points, dtype=np.float64)
        self.conn.send_bytes(_REQ.pack(seq, len(pts)) + pts.tobytes())
        self.in_flight += 1
        return True

    def poll(self) -> list[tuple[int, np.ndarray | None, float]]:
        """Finished frames: (seq, pose or None when registration failed, seconds)."""
        out = []
        while self.in_flight and self.conn.poll():
            try:
                vals = _RES.unpack(self.conn.recv_bytes())
            except (EOFError, OSError):
                self.in_flight = 0
                break
            self.in_flight -= 1
            if vals[1] < 0:  # not registered: handed back without a pose, so it is not waited for
                self.failed += 1
                out.append((int(vals[0]), None, 0.0))
                continue
            out.append((int(vals[0]), np.array(vals[2:]).reshape(4, 4), float(vals[1])))
        return out

    def close(self) -> None:
        try:
            self.conn.send_bytes(b"")
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout=1.0)
        self.conn.close()


class GravityAligner:
    """Gravity in the sensor frame from the first calm window of accelerometer samples: `n`
    samples in a row with no rate above `max_rate` and no specific force's norm farther than
    `max_acc_dev` from the window's mean (a limp head swinging on the hoist is not calm; the slow
    stand-up ramp is). Each sample's specific force is turned into the frame of the window's last
    sample with the gyro, so the sensor may turn slowly meanwhile. The mean itself need only be
    within `max_scale_dev` of 1 g: at rest a MEMS accelerometer reads 1 g give or take its offset
    and scale error, which the tracker divides out (FAST-LIO rescales by the mean's norm alike)."""

    def __init__(self, n: int, max_rate: float = 0.5, max_acc_dev: float = 0.02, max_bias: float = 0.02,
                 max_scale_dev: float = 0.15):
        self.n = max(1, n)
        self.max_rate, self.max_acc_dev, self.max_bias = max_rate, max_acc_dev, max_bias
        self.max_scale_dev = max_scale_dev
        self._window: deque[ImuSample] = deque(maxlen=self.n)
        self._calm = 0  # samples in a row within the rate and scale bounds
        self.t_ns: int | None = None  # time of the window's last sample: mean_acc is in that frame
        self.gyro_bias = np.zeros(3)
        self.mean_acc = np.array([0.0, 0.0, 1.0])

    @property
    def done(self) -> bool:
        return self.t_ns is not None

    def add(self, s: ImuSample) -> None:
        if self.done:
            return
        self._window.append(s)
        calm = (float(np.linalg.norm(s.gyro)) <= self.max_rate
                and abs(float(np.linalg.norm(s.acc)) - 1.0) <= self.max_scale_dev)
        self._calm = self._calm + 1 if calm else 0
        if self._calm >= self.n and self._steady():
            self._align()

    def _steady(self) -> bool:
        """Every specific force's norm in the window within max_acc_dev of the window's mean norm:
        judged on the whole window, so one noisy sample ends no run that the next ones would keep."""
        norms = np.linalg.norm([s.acc for s in self._window], axis=1)
        return bool(np.abs(norms - norms.mean()).max() <= self.max_acc_dev)

    def _align(self) -> None:
        w = list(self._window)
        gyro = np.array([s.gyro for s in w])
        mean_gyro = gyro.mean(axis=0)
        # standing still, the mean rate is the bias; turning slowly, it is mostly motion
        self.gyro_bias = mean_gyro if float(np.linalg.norm(mean_gyro)) <= self.max_bias else np.zeros(3)
        r = np.eye(3)  # frame of sample k in the frame of the first sample
        acc = np.zeros(3)
        for k, s in enumerate(w):
            if k:
                r = r @ so3_exp((s.gyro - self.gyro_bias) * (s.t_ns - w[k - 1].t_ns) * 1e-9)
            acc += r @ s.acc
        self.mean_acc = r.T @ (acc / len(w))  # in the last sample's frame
        self.t_ns = w[-1].t_ns
        self._window.clear()


@dataclass
class PoseEstimate:
    t_ns: int
    r_mb: np.ndarray  # base orientation in the map (3x3)
    p_mb: np.ndarray  # base position in the map
    omega_b: np.ndarray  # base angular rate, base frame (rad/s)
    v_m: np.ndarray  # base velocity, map frame (m/s)


class PositionFilter:
    """Sensor position and velocity in the map frame: a Kalman filter per axis driven by the
    accelerometer (gravity removed) at IMU rate and corrected by LiDAR positions. Those come
    late (KISS-ICP takes tens of ms): the filter steps back to the LiDAR time, corrects, and
    replays the IMU since. It smooths KISS-ICP's frame-to-frame jitter (centimetres on the
    emulated course) with the IMU's motion; meas_std is set for that jitter."""

    def __init__(self, meas_std: tuple[float, float, float] = (0.05, 0.05, 0.04), acc_std: float = 0.5,
                 history: int = 200):
        self.r = np.asarray(meas_std, dtype=float) ** 2
        self.q = acc_std ** 2
        self.t: int | None = None
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.cov = np.zeros((3, 3))  # per axis: P00, P01, P11
        # the latest measurement's distance from the position predicted for its time: the filter
        # spreads a jump of the measurements over a second or so, this shows it whole
        self.innovation_m = 0.0
        self._hist: deque[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=history)

    @property
    def ready(self) -> bool:
        return self.t is not None

    def _step(self, dt: float, a: np.ndarray) -> None:
        p00, p01, p11 = self.cov
        q = self.q
        self.p = self.p + self.v * dt + 0.5 * a * dt * dt
        self.v = self.v + a * dt
        self.cov = np.array([p00 + 2 * dt * p01 + dt * dt * p11 + q * dt ** 4 / 4,
                             p01 + dt * p11 + q * dt ** 3 / 2, p11 + q * dt * dt])

    def predict(self, t_ns: int, a_m: np.ndarray) -> None:
        if self.t is None or t_ns <= self.t:
            return
        self._step((t_ns - self.t) * 1e-9, a_m)
        self.t = t_ns
        self._hist.append((t_ns, self.p.copy(), self.v.copy(), self.cov.copy(), np.asarray(a_m, dtype=float)))

    def correct(self, t_ns: int, p_meas: np.ndarray) -> np.ndarray:
        """Fold in a position measured at t_ns (at or before now); the position at t_ns."""
        if self.t is None:
            self.t, self.p, self.v = t_ns, np.array(p_meas, dtype=float), np.zeros(3)
            self.cov = np.array([self.r, np.zeros(3), np.full(3, 1.0)])
            return self.p.copy()
        later = [h for h in self._hist if h[0] > t_ns]
        before = [h for h in self._hist if h[0] <= t_ns]
        if before:  # back to the last state at or before the measurement
            self.t, self.p, self.v, self.cov = before[-1][0], before[-1][1].copy(), before[-1][2].copy(), before[-1][3].copy()
        if later and t_ns > self.t:  # up to the measurement time with the acceleration of that step
            self._step((t_ns - self.t) * 1e-9, later[0][4])
            self.t = t_ns
        p00, p01, p11 = self.cov
        k0, k1 = p00 / (p00 + self.r), p01 / (p00 + self.r)
        innov = np.asarray(p_meas, dtype=float) - self.p
        self.innovation_m = float(np.linalg.norm(innov))
        self.p = self.p + k0 * innov
        self.v = self.v + k1 * innov
        self.cov = np.array([p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01])
        at_meas = self.p.copy()
        self._hist = deque(before, maxlen=self._hist.maxlen)
        for t, _, _, _, a in later:  # replay the IMU since
            self.predict(t, a)
        return at_meas


class PoseTracker:
    """LiDAR poses (late, 10 Hz) + gyro (200 Hz) -> the base pose now.

    `t_base_sensor` is the sensor pose in the base frame (4x4, from the model's kinematics)."""

    def __init__(self, t_base_sensor: np.ndarray, gravity_samples: int = 100, history_s: float = 1.0,
                 position: PositionFilter | None = None, gravity_max_rate: float = 0.5, rotation_gain: float = 1.0):
        self.aligner = GravityAligner(gravity_samples, gravity_max_rate)
        self.r_map_s0: np.ndarray | None = None  # map <- S0, at the first LiDAR pose
        self.set_extrinsic(t_base_sensor)
        self._gyro: deque[ImuSample] = deque(maxlen=int(400 * history_s))
        self.lidar: tuple[int, np.ndarray] | None = None  # t, T_map_sensor
        self.v_m = np.zeros(3)  # sensor velocity in the map frame
        self._t_prop: int | None = None
        self._r_prop = np.eye(3)
        self._omega_s = np.zeros(3)
        self.position = position or PositionFilter()
        self._g = 1.0  # accelerometer reading at rest (g), from the alignment
        self.rotation_gain = rotation_gain

    @property
    def ready(self) -> bool:
        return self.aligner.done and self.lidar is not None

    def set_extrinsic(self, t_base_sensor: np.ndarray) -> None:
        """The sensor pose in the base frame now (forward kinematics of the measured joints)."""
        self.t_sb = inv_pose(t_base_sensor)  # base in the sensor frame
        self.r_bs = t_base_sensor[:3, :3]

    def on_imu(self, s: ImuSample) -> None:
        self.aligner.add(s)
        if self.aligner.done and self._g == 1.0:
            self._g = float(np.linalg.norm(self.aligner.mean_acc))
        self._gyro.append(s)
        self._omega_s = s.gyro - self.aligner.gyro_bias
        if self._t_prop is not None and s.t_ns > self._t_prop:
            self._r_prop = self._r_prop @ so3_exp(self._omega_s * (s.t_ns - self._t_prop) * 1e-9)
            self._t_prop = s.t_ns
            acc_m = (self._r_prop @ s.acc - (0.0, 0.0, self._g)) * G
            self.position.predict(s.t_ns, acc_m)

    def rotation_to(self, t_ns: np.ndarray, t_ref_ns: int) -> np.ndarray:
        """Per time in t_ns, the gyro rotation vector from that time to t_ref (sensor frame):
        the integral of the bias-corrected rate."""
        if not self._gyro:
            return np.zeros((len(t_ns), 3))
        ts = np.array([s.t_ns for s in self._gyro], dtype=np.int64)
        w = np.array([s.gyro for s in self._gyro]) - self.aligner.gyro_bias
        first = int(min(t_ns.min(initial=t_ref_ns), t_ref_ns))
        keep = ts >= first - 10_000_000
        ts, w = ts[keep], w[keep]
        if len(ts) == 0:
            return np.outer((t_ref_ns - t_ns) * 1e-9, self._omega_s)
        # sample k's rate holds from the previous sample's time to its own (the rate it measured
        # over that interval); the latest rate is held beyond it up to t_ref
        grid = np.concatenate([[min(first, ts[0])], ts, [max(t_ref_ns, ts[-1])]])
        rate = np.vstack([w, w[-1:]])
        cum = np.vstack([np.zeros(3), np.cumsum(rate * (np.diff(grid) * 1e-9)[:, None], axis=0)])
        at = np.stack([np.interp(t_ns, grid, cum[:, i]) for i in range(3)], axis=1)
        ref = np.array([np.interp(t_ref_ns, grid, cum[:, i]) for i in range(3)])
        return ref - at

    def velocity_sensor(self) -> np.ndarray:
        """Sensor velocity in its own frame (for deskewing the next frame)."""
        if self.lidar is None:
            return np.zeros(3)
        return self.lidar[1][:3, :3].T @ self.v_m

    def on_lidar(self, t_ns: int, t_s0_s: np.ndarray) -> None:
        """A LiDAR pose (KISS-ICP, S0 frame) for time t_ns; `lidar` keeps it in the map frame
        with the filtered position."""
        if self.r_map_s0 is None:  # S0 is the sensor frame now: gravity turned from the alignment time
            theta = self.rotation_to(np.array([self.aligner.t_ns], dtype=np.int64), t_ns)[0]
            self.r_map_s0 = gravity_frame(so3_exp(theta).T @ self.aligner.mean_acc)  # specific force at rest points up
        t_ms = pose(self.r_map_s0, np.zeros(3)) @ t_s0_s
        if self.lidar is not None and self.rotation_gain < 1.0 and self._gyro and self._gyro[0].t_ns <= self.lidar[0] < t_ns:
            # the previous attitude turned by the gyro to t_ns, then a step toward KISS-ICP's
            r_pred = self.lidar[1][:3, :3] @ so3_exp(self.rotation_to(np.array([self.lidar[0]], dtype=np.int64), t_ns)[0])
            t_ms[:3, :3] = r_pred @ so3_exp(self.rotation_gain * so3_log(r_pred.T @ t_ms[:3, :3]))
        t_ms[:3, 3] = self.position.correct(t_ns, t_ms[:3, 3])
        self.lidar = (t_ns, t_ms)
        self.v_m = self.position.v.copy()
        # re-propagate from the new LiDAR pose with the gyro samples after it
        r, t_prev = t_ms[:3, :3].copy(), t_ns
        for s in self._gyro:
            if s.t_ns > t_prev:
                r = r @ so3_exp((s.gyro - self.aligner.gyro_bias) * (s.t_ns - t_prev) * 1e-9)
                t_prev = s.t_ns
        self._r_prop, self._t_prop = r, t_prev

    def estimate(self) -> PoseEstimate | None:
        """The base pose at the newest IMU time after the latest LiDAR pose."""
        if not self.ready:
            return None
        t_l, t_ms = self.lidar
        p_s = self.position.p + self.position.v * (self._t_prop - self.position.t) * 1e-9
        self.v_m = self.position.v.copy()
        t_ms_now = pose(self._r_prop, p_s)
        t_mb = t_ms_now @ self.t_sb
        omega_b = self.r_bs @ self._omega_s
        # the filter tracks the sensor; the base, a lever arm away, moves by omega x arm besides
        # (turning on the spot the base stands while a sensor 0.3 m ahead runs at 0.3 m/s)
        v_b = self.v_m + self._r_prop @ np.cross(self._omega_s, self.t_sb[:3, 3])
        return PoseEstimate(self._t_prop, t_mb[:3, :3], t_mb[:3, 3], omega_b, v_b)
