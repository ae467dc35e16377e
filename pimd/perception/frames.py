"""LiDAR frames and IMU samples as the rest of perception sees them, and the assembly of
frames from point packets by time (a frame is every point whose time falls in one period)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ImuSample:
    t_ns: int
    gyro: np.ndarray  # (3,) rad/s, sensor frame
    acc: np.ndarray  # (3,) g, sensor frame


@dataclass
class LidarFrame:
    points: np.ndarray  # (n, 3) float64, metres, sensor frame; only finite returns
    t_ns: np.ndarray  # (n,) int64 per-point time
    t0_ns: int  # frame window [t0, t1)
    t1_ns: int
    seq: int = 0
    packets: int = 0
    lost_packets: int = 0  # udp_cnt gaps inside this frame
    dropped_points: int = 0  # non-finite or 'no return' points removed


def clean_points(xyz: np.ndarray, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Drop non-finite points and the sensor's (0, 0, 0) 'no return'."""
    keep = np.isfinite(xyz).all(axis=1) & (np.abs(xyz).sum(axis=1) > 0)
    return xyz[keep], t_ns[keep], int(len(xyz) - np.count_nonzero(keep))


@dataclass
class FrameAssembler:
    """Collects point chunks into frames of `period_ns`; a frame is emitted when the first
    chunk of a later period arrives (or on flush). Chunks that straddle a boundary are split."""

    period_ns: int = 100_000_000
    max_points: int = 400_000  # bound per frame; beyond it points are dropped and counted
    _parts: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    _window: int | None = None
    _count: int = 0
    _packets: int = 0
    _lost: int = 0
    _dropped: int = 0
    _seq: int = 0
    empty_frames: int = 0
    overflow_points: int = 0

    def add(self, xyz: np.ndarray, t_ns: np.ndarray, lost_before: int = 0) -> list[LidarFrame]:
        """Add one packet's points; returns the frames this completes (usually none or one).
        Windows follow the raw point times, so packets of 'no return' points still advance them."""
        out: list[LidarFrame] = []
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        t_ns = np.asarray(t_ns, dtype=np.int64)
        self._lost += lost_before
        self._packets += 1
        if not len(t_ns):
            return out
        win = t_ns // self.period_ns
        if self._window is None:
            self._window = int(win[0])
        late = win < self._window  # points of a frame already sent
        if late.any():
            self._dropped += int(np.count_nonzero(late))
            xyz, t_ns, win = xyz[~late], t_ns[~late], win[~late]
        while len(t_ns):
            here = win == self._window
            if here.all():
                self._push(xyz, t_ns)
                break
            self._push(xyz[here], t_ns[here])
            out.append(self._emit())
            xyz, t_ns, win = xyz[~here], t_ns[~here], win[~here]
            self._window = int(win.min())
        return out

    def _push(self, xyz: np.ndarray, t_ns: np.ndarray) -> None:
        xyz, t_ns, dropped = clean_points(xyz, t_ns)
        self._dropped += dropped
        room = self.max_points - self._count
        if len(xyz) > room:
            self.overflow_points += len(xyz) - room
            xyz, t_ns = xyz[:room], t_ns[:room]
        if len(xyz):
            self._parts.append((xyz, t_ns))
            self._count += len(xyz)

    def _emit(self) -> LidarFrame:
        t0 = self._window * self.period_ns
        if self._parts:
            pts = np.concatenate([p for p, _ in self._parts])
            ts = np.concatenate([t for _, t in self._parts])
        else:
            pts, ts = np.zeros((0, 3)), np.zeros(0, dtype=np.int64)
            self.empty_frames += 1
        f = LidarFrame(pts, ts, t0, t0 + self.period_ns, self._seq, self._packets, self._lost, self._dropped)
        self._seq += 1
        self._parts, self._count, self._packets, self._lost, self._dropped = [], 0, 0, 0, 0
        return f

    def flush(self) -> LidarFrame | None:
        if self._window is None or (not self._parts and not self._packets):
            return None
        f = self._emit()
        self._window += 1
        return f
