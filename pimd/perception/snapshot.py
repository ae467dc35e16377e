"""What the perception side publishes for the sampler: the hole-filled map, which cells were
really measured, where stair edges cut cells, the raster the sampler reads (the window at
sub-cell resolution with edges resolved), the map's time and the latest base pose estimate; in process memory (lockstep) or in shared memory under a seqlock: the control
process reads it in place without ever waiting, and a read that overlapped a write is retried
(see SharedSnapshot.consistent)."""
from __future__ import annotations

from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

# header doubles: seq, n, resolution, origin x, y, map_t, pose_t, r_mb (9), p_mb (3), omega_b (3), v_m (3), frames,
# raster origin x, y, resolution, rows, columns
_H = 32
_SEQ, _N, _RES, _OX, _OY, _MAPT, _POSET = range(7)
_R, _P, _W, _V = slice(7, 16), slice(16, 19), slice(19, 22), slice(22, 25)
_FRAMES = 25
_RX, _RY, _RRES, _RROWS, _RCOLS = range(26, 31)


@dataclass
class Raster:
    """The surface the sampler reads: the map window at sub-cell resolution, with stair edges
    and the cells' point extent already resolved (a sub-cell takes the level of its side), so
    a sample is one lookup. cells: (rows * cols, 2) float64, row-major, x = row: terrain z
    (NaN: a hole nothing filled) and the source cell's kind: 0.0 an unsupported hole, 1.0
    measured or supported (MapSnapshot.supported), 2.0 valid only by the start-up prior (assumed,
    not yet seen)."""

    cells: np.ndarray
    shape: tuple[int, int]
    origin: np.ndarray  # (2,) map xy of sub-cell (0, 0)'s corner
    resolution: float


@dataclass
class MapSnapshot:
    """Layers are (n, n), row = x cell, column = y cell, map frame.

    elevation: terrain z, hole-filled, NaN where nothing could fill. In cells cut by a stair
    edge (edge_nx not NaN) the surface is edge_hi on the side where p . (nx, ny) > edge_d and
    edge_lo on the other: the edge line from the vertical-face points, the levels from the
    cells beside it. bound_*: the extent (cell units, 0..1) of the points fused in the cell
    along x (u) and y (v), NaN where none. Edge and extent layers may be None (none known).
    `raster`: what the sampler reads, made from the layers by the producer
    (pimd.perception.sampler.rasterize); None: the sampler makes it from the layers."""

    elevation: np.ndarray
    measured: np.ndarray  # bool: the cell holds fused measurements or the start-up prior (before filling)
    origin: np.ndarray  # (2,) map xy of cell (0, 0)'s corner
    resolution: float
    map_t: float  # s, time of the newest fused frame (-inf: none yet)
    pose_t: float  # s, time of the pose estimate (-inf: none yet)
    r_mb: np.ndarray  # (3, 3)
    p_mb: np.ndarray  # (3,)
    omega_b: np.ndarray  # (3,) rad/s, base frame
    v_m: np.ndarray  # (3,) m/s, map frame
    frames: int = 0
    edge_nx: np.ndarray | None = None
    edge_ny: np.ndarray | None = None
    edge_d: np.ndarray | None = None
    edge_hi: np.ndarray | None = None
    edge_lo: np.ndarray | None = None
    bound_u0: np.ndarray | None = None
    bound_u1: np.ndarray | None = None
    bound_v0: np.ndarray | None = None
    bound_v1: np.ndarray | None = None
    raster: Raster | None = None
    # bool: measured, or a hole filled from a measured cell within the fill neighbourhood (None: as measured)
    supported: np.ndarray | None = None
    assumed: np.ndarray | None = None  # bool: of the measured cells, those holding only the prior (None: none)

    @classmethod
    def empty(cls, n: int, resolution: float) -> "MapSnapshot":
        return cls(np.full((n, n), np.nan, dtype=np.float32), np.zeros((n, n), dtype=bool), np.zeros(2), resolution,
                   -np.inf, -np.inf, np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3))


class SharedSnapshot:
    """A MapSnapshot in shared memory (elevation, measured, the raster up to `raster_max`
    sub-cells, times and pose). One writer process, any number of readers."""

    def __init__(self, n: int, raster_max: int, name: str | None = None, create: bool = False):
        self.n = n
        cells = n * n
        size = _H * 8 + cells * 4 + cells + raster_max * 2 * 8
        self.shm = shared_memory.SharedMemory(name=name, create=create, size=size if create else 0)
        buf = self.shm.buf
        self.header = np.ndarray((_H,), dtype=np.float64, buffer=buf)
        self.raster = np.ndarray((raster_max, 2), dtype=np.float64, buffer=buf, offset=_H * 8)
        off = _H * 8 + raster_max * 16
        self.elevation = np.ndarray((n, n), dtype=np.float32, buffer=buf, offset=off)
        self.measured = np.ndarray((n, n), dtype=np.bool_, buffer=buf, offset=off + cells * 4)
        if create:
            self.header[:] = 0.0
            self.header[_N] = n
            self.header[_MAPT] = self.header[_POSET] = -np.inf
            self.elevation[:] = np.nan
            self.raster[:] = np.nan
        self.torn_reads = 0

    @property
    def name(self) -> str:
        return self.shm.name

    def _begin(self) -> None:
        self.header[_SEQ] += 1.0  # odd: writing

    def _end(self) -> None:
        self.header[_SEQ] += 1.0

    def write_map(self, s: MapSnapshot) -> None:
        """`s.raster` must be set (the producer's) and fit in raster_max."""
        r = s.raster
        m = r.shape[0] * r.shape[1]
        self._begin()
        self.elevation[:] = s.elevation
        self.measured[:] = s.measured
        self.raster[:m] = r.cells
        h = self.header
        h[_RES], h[_OX], h[_OY], h[_MAPT], h[_FRAMES] = s.resolution, s.origin[0], s.origin[1], s.map_t, s.frames
        h[_RX], h[_RY], h[_RRES], h[_RROWS], h[_RCOLS] = r.origin[0], r.origin[1], r.resolution, r.shape[0], r.shape[1]
        self._write_pose(s)
        self._end()

    def write_pose(self, s: MapSnapshot) -> None:
        self._begin()
        self._write_pose(s)
        self._end()

    def _write_pose(self, s: MapSnapshot) -> None:
        h = self.header
        h[_POSET] = s.pose_t
        h[_R] = s.r_mb.ravel()
        h[_P], h[_W], h[_V] = s.p_mb, s.omega_b, s.v_m

    def seq(self) -> float:
        return float(self.header[_SEQ])

    def view(self) -> MapSnapshot:
        """The snapshot in place: elevation, measured and the raster are views into shared
        memory (the writer may change them underneath: check `consistent(seq)` after using them)."""
        h = self.header
        shape = (int(h[_RROWS]), int(h[_RCOLS]))
        raster = Raster(self.raster[:shape[0] * shape[1]], shape, h[_RX:_RY + 1].copy(), float(h[_RRES]))
        return MapSnapshot(self.elevation, self.measured, h[_OX:_OY + 1].copy(), float(h[_RES]),
                           float(h[_MAPT]), float(h[_POSET]), h[_R].reshape(3, 3).copy(), h[_P].copy(), h[_W].copy(),
                           h[_V].copy(), int(h[_FRAMES]), raster=raster)

    def consistent(self, seq_before: float) -> bool:
        """True when no write began or ended since seq_before was read (and none was running)."""
        ok = int(seq_before) % 2 == 0 and self.header[_SEQ] == seq_before
        if not ok:
            self.torn_reads += 1
        return ok

    def close(self, unlink: bool = False) -> None:
        # drop the numpy views first: shared memory cannot close while they are exported
        del self.header, self.raster, self.elevation, self.measured
        self.shm.close()
        if unlink:
            self.shm.unlink()


class SharedText:
    """A small text slot (stats as JSON) in shared memory, same seqlock discipline."""

    def __init__(self, size: int = 1 << 16, name: str | None = None, create: bool = False):
        self.shm = shared_memory.SharedMemory(name=name, create=create, size=size if create else 0)
        self.head = np.ndarray((2,), dtype=np.int64, buffer=self.shm.buf)  # seq, length
        self.body = np.ndarray((self.shm.size - 16,), dtype=np.uint8, buffer=self.shm.buf, offset=16)
        if create:
            self.head[:] = 0
        self._last = ""

    @property
    def name(self) -> str:
        return self.shm.name

    def write(self, text: str) -> None:
        raw = np.frombuffer(text.encode()[:len(self.body)], dtype=np.uint8)
        self.head[0] += 1
        self.body[:len(raw)] = raw
        self.head[1] = len(raw)
        self.head[0] += 1

    def read(self, tries: int = 4) -> str:
        for _ in range(tries):
            s0 = int(self.head[0])
            if s0 % 2:
                continue
            text = self.body[:int(self.head[1])].tobytes().decode(errors="replace")
            if int(self.head[0]) == s0:
                self._last = text
                return text
        return self._last

    def close(self, unlink: bool = False) -> None:
        del self.head, self.body
        self.shm.close()
        if unlink:
            self.shm.unlink()


class SharedVector:
    """A float64 vector (the measured joint positions) from the control process to the
    perception worker, same seqlock discipline; the writer never waits."""

    def __init__(self, n: int, name: str | None = None, create: bool = False):
        self.n = n
        self.shm = shared_memory.SharedMemory(name=name, create=create, size=(n + 1) * 8 if create else 0)
        self.buf = np.ndarray((n + 1,), dtype=np.float64, buffer=self.shm.buf)  # seq, values
        if create:
            self.buf[:] = 0.0

    @property
    def name(self) -> str:
        return self.shm.name

    def write(self, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64).ravel()
        if len(v) != self.n:  # the reader counts bad vectors; this one has no room for it
            v = np.full(self.n, np.nan)
        self.buf[0] += 1.0
        self.buf[1:] = v
        self.buf[0] += 1.0

    def read(self, last_seq: int, tries: int = 4) -> tuple[int, np.ndarray] | None:
        """(seq, values) when a write newer than last_seq is complete, else None."""
        for _ in range(tries):
            s0 = int(self.buf[0])
            if s0 % 2 or s0 == last_seq:
                if s0 == last_seq:
                    return None
                continue
            v = self.buf[1:].copy()
            if int(self.buf[0]) == s0:
                return s0, v
        return None

    def close(self, unlink: bool = False) -> None:
        del self.buf
        self.shm.close()
        if unlink:
            self.shm.unlink()
