"""The 96 heights: gravity- and yaw-aligned around the base, hole filling, age and validity."""
import math

import numpy as np
import pytest

from pimd.contract import HeightGrid
from pimd.perception.geometry import rot_rpy
from pimd.perception.sampler import (FillConfig, HeightSampler, edge_split, fill_holes, fill_window, nearest_fill,
                                     raster_capacity,
                                     rasterize)
from pimd.perception.snapshot import MapSnapshot, SharedSnapshot

GRID = HeightGrid(nx=12, ny=8, length_x=1.2, length_y=0.8, offset=-1.0, scale=1.0, clip=1.0)
RES, N = 0.04, 100


def snapshot(height, r_mb=np.eye(3), p_mb=(0.0, 0.0, 1.0), t=1.0) -> MapSnapshot:
    origin = np.array([-2.0, -2.0])
    c = origin[0] + (np.arange(N) + 0.5) * RES
    gx, gy = np.meshgrid(c, c, indexing="ij")
    elev = height(gx, gy).astype(np.float32)
    return MapSnapshot(elev, np.ones((N, N), dtype=bool), origin, RES, t, t, np.asarray(r_mb, dtype=float),
                       np.asarray(p_mb, dtype=float), np.zeros(3), np.zeros(3), 1)


def expected(height, yaw, base_xy=(0.0, 0.0)):
    p = GRID.points()
    c, s = math.cos(yaw), math.sin(yaw)
    x = base_xy[0] + c * p[:, 0] - s * p[:, 1]
    y = base_xy[1] + s * p[:, 0] + c * p[:, 1]
    return height(x, y)


def ramp(x, y):
    return 0.5 * x + 0.2 * y


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, 0.7, -2.5])
def test_points_follow_the_base_yaw(yaw):
    h = HeightSampler(GRID).sample(snapshot(ramp, rot_rpy(0, 0, yaw)), 1.0)
    # cell lookup: within half a cell of slope
    np.testing.assert_allclose(h.z, expected(ramp, yaw), atol=0.5 * RES * (0.5 + 0.2) + 1e-6)
    assert h.base_z == 1.0 and h.valid_fraction == 1.0 and h.age_s == 0.0


def test_a_tilted_base_samples_the_same_ground_points():
    """Gravity aligned: roll and pitch move nothing; only yaw (and position) does."""
    flat = HeightSampler(GRID).sample(snapshot(ramp, rot_rpy(0, 0, 0.4), (0.3, -0.2, 0.9)), 1.0)
    tilted = HeightSampler(GRID).sample(snapshot(ramp, rot_rpy(0.3, -0.25, 0.4), (0.3, -0.2, 0.9)), 1.0)
    np.testing.assert_array_equal(flat.z, tilted.z)
    np.testing.assert_allclose(tilted.z, expected(ramp, 0.4, (0.3, -0.2)), atol=0.02)


def test_encode_gives_heights_relative_to_the_base():
    h = HeightSampler(GRID).sample(snapshot(lambda x, y: np.full_like(x, 0.15), p_mb=(0, 0, 1.15)), 1.0)
    np.testing.assert_allclose(GRID.encode(h.z, h.base_z), 0.0, atol=1e-6)  # 1 m above flat ground = offset


def test_pose_is_propagated_to_the_tick_with_gyro_and_velocity():
    s = snapshot(ramp, t=1.0)
    s.omega_b = np.array([0.0, 0.0, 1.0])  # yaw rate, base frame
    s.v_m = np.array([1.0, 0.0, 0.0])
    h = HeightSampler(GRID).sample(s, 1.05)
    np.testing.assert_allclose(h.z, expected(ramp, 0.05, (0.05, 0.0)), atol=0.02)
    assert h.base_z == 1.0 and abs(h.age_s - 0.05) < 1e-9


def test_missing_stale_and_partial_maps():
    sampler = HeightSampler(GRID)
    none = sampler.sample(None, 1.0)
    assert none.valid_fraction == 0.0 and math.isinf(none.age_s)
    np.testing.assert_allclose(GRID.encode(none.z, none.base_z), 0.0)  # nominal flat ground
    stale = sampler.sample(snapshot(ramp, t=1.0), 1.5)
    assert stale.valid_fraction == 0.0 and stale.age_s == 0.5
    s = snapshot(ramp)
    s.measured[:50, :] = False  # the rear half was never seen (filled cells keep their values)
    half = sampler.sample(s, 1.0)
    assert half.valid_fraction == 0.5
    s.elevation[:, :] = np.nan  # nothing could be filled: nominal ground, nothing valid
    s.measured[:] = False
    empty = sampler.sample(s, 1.0)
    assert empty.valid_fraction == 0.0 and np.isfinite(empty.z).all()


def brute_nearest(elev, measured):
    src = np.argwhere(measured)
    out = np.empty(elev.shape)
    for i, j in np.ndindex(elev.shape):
        d = (src[:, 0] - i) ** 2 + (src[:, 1] - j) ** 2
        best = src[d == d.min()]
        out[i, j] = elev[tuple(best[0])] if len(best) == 1 else np.nan  # ties: any of them is right
    return out


def test_nearest_fill_is_the_nearest_measured_cell():
    rng = np.random.default_rng(3)
    elev = rng.normal(size=(40, 40))
    measured = rng.random((40, 40)) < 0.1
    measured[10:30, 10:30] = False
    got, d2 = nearest_fill(elev, measured, 40, slice(0, 40), slice(0, 40))
    want = brute_nearest(elev, measured)
    unique = np.isfinite(want)
    np.testing.assert_allclose(got[unique], want[unique].astype(np.float32))
    assert np.isfinite(got).all()
    mi, mj = np.nonzero(measured)
    gi, gj = np.mgrid[0:40, 0:40]
    brute_d2 = ((gi[..., None] - mi) ** 2 + (gj[..., None] - mj) ** 2).min(axis=-1)
    np.testing.assert_array_equal(d2, brute_d2)
    limited, _ = nearest_fill(elev, measured, 2, slice(0, 40), slice(0, 40))
    assert np.isnan(limited[20, 20]) and limited[measured].tolist() == elev[measured].astype(np.float32).tolist()


def test_fill_rules_nearest_min_max():
    elev = np.zeros((50, 50))
    elev[:, 25:] = 0.3  # a step
    measured = np.ones((50, 50), dtype=bool)
    measured[22:28, 24:26] = False  # a hole across it
    res = 0.04
    near, sup = fill_holes(elev, measured, (25, 25), FillConfig("nearest", window_m=1.0), res)
    lo, _ = fill_holes(elev, measured, (25, 25), FillConfig("min", neighbourhood_m=0.12, window_m=1.0), res)
    hi, _ = fill_holes(elev, measured, (25, 25), FillConfig("max", neighbourhood_m=0.12, window_m=1.0), res)
    assert sup.all()  # every hole cell is within 0.2 m of a measured one
    assert near[25, 24] == 0.0 and near[25, 25] == np.float32(0.3)
    assert (lo[22:28, 24:26] == 0.0).all() and (hi[22:28, 24:26] == np.float32(0.3)).all()
    assert np.isnan(near[0, 0])  # outside the window around the base: not filled, not used


def test_shared_snapshot_round_trip():
    s = snapshot(ramp, rot_rpy(0.1, 0.0, 0.5), (1.0, 2.0, 3.0), t=4.0)
    s.raster = rasterize(s, FillConfig(), fill_window((N, N), (N // 2, N // 2), FillConfig(), RES))
    cap = raster_capacity(N, FillConfig(), RES)
    w = SharedSnapshot(N, cap, create=True)
    r = SharedSnapshot(N, cap, name=w.name)
    try:
        assert r.view().frames == 0
        w.write_map(s)
        seq = r.seq()
        got = r.view()
        np.testing.assert_array_equal(got.elevation, s.elevation)
        np.testing.assert_allclose(got.r_mb, s.r_mb)
        assert got.map_t == 4.0 and got.frames == 1 and got.p_mb.tolist() == [1.0, 2.0, 3.0]
        np.testing.assert_array_equal(HeightSampler(GRID).sample(got, 4.0).z, HeightSampler(GRID).sample(s, 4.0).z)
        assert r.consistent(seq)
        s.p_mb = np.array([5.0, 5.0, 5.0])
        w.write_pose(s)
        assert not r.consistent(seq) and r.torn_reads == 1  # a write happened meanwhile
        assert r.view().p_mb.tolist() == [5.0, 5.0, 5.0]
        w.header[0] += 1  # a writer stuck mid-write
        assert not r.consistent(r.seq())
    finally:
        r.close()
        w.close(unlink=True)


def test_a_sample_in_a_cell_across_a_stair_edge_takes_its_side():
    def stairs(x, y):
        return np.where(x < 0.31, 0.0, 0.15)  # an edge at x = 0.31, inside the cell [0.28, 0.32)

    s = snapshot(stairs)
    face = np.zeros((N, N), dtype=bool)
    i = int((0.31 + 2.0) / RES)
    face[i, :] = True
    fx = np.full((N, N), 0.31)
    fy = np.zeros((N, N))
    s.edge_nx, s.edge_ny, s.edge_d, s.edge_hi, s.edge_lo = edge_split(s.elevation, face, fx, fy)
    assert s.edge_nx[i, 50] == 1.0 and s.edge_hi[i, 50] == np.float32(0.15) and s.edge_lo[i, 50] == 0.0
    step = HeightSampler(GRID, fill=FillConfig(blur_sigma_m=0.0))
    for dx in (0.045, 0.065):  # the grid column x = 0.25 + dx lies in the cut cell, below / above the edge
        s.p_mb = np.array([dx, 0.0, 1.0])
        z = step.sample(s, 1.0).z
        np.testing.assert_allclose(z, expected(stairs, 0.0, (dx, 0.0)), atol=1e-6)
        assert z[8 * 8] == (0.0 if dx < 0.06 else np.float32(0.15))  # column 8 is x = 0.25
    # blurred (the default): the sample reads its 1 cm sub-cell, which holds the step at 0.31
    # convolved with the Gaussian along x (the edge runs along y)
    blurred = HeightSampler(GRID)
    c = FillConfig()
    sig = c.blur_sigma_m / 0.01
    k = np.arange(-math.ceil(c.blur_reach * sig), math.ceil(c.blur_reach * sig) + 1)
    taps = np.exp(-0.5 * (k / sig) ** 2)
    got = []
    for dx in (0.02, 0.035, 0.045, 0.052, 0.058, 0.065, 0.075, 0.095, 0.11):
        s.p_mb = np.array([dx, 0.0, 1.0])
        sub_centre = (np.floor((0.25 + dx + 2.0) / 0.01) + 0.5) * 0.01 - 2.0
        want = 0.15 * np.sum(taps * (sub_centre + 0.01 * k > 0.31)) / np.sum(taps)
        got.append(blurred.sample(s, 1.0).z[8 * 8])
        assert got[-1] == pytest.approx(want, abs=1e-6), dx
    assert got[0] == pytest.approx(0.0, abs=1e-6) and got[-1] == pytest.approx(0.15, abs=1e-6)
    assert np.all(np.diff(got) >= 0)


def test_pose_jumps_are_reported():
    sampler = HeightSampler(GRID)
    s = snapshot(ramp)
    s.v_m = np.array([0.5, 0.0, 0.0])
    assert sampler.sample(s, 1.0).pose_jump_m == 0.0
    s.p_mb = np.array([0.01, 0.0, 1.0])  # 1 cm in 20 ms at 0.5 m/s: explained by the motion
    s.pose_t = 1.02
    assert sampler.sample(s, 1.02).pose_jump_m < 1e-9
    s.p_mb = np.array([0.20, 0.0, 1.0])  # 19 cm more in the next 20 ms: a correction
    s.pose_t = 1.04
    assert abs(sampler.sample(s, 1.04).pose_jump_m - 0.18) < 1e-9


def test_a_sample_beyond_its_cells_points_takes_the_next_cell():
    """A stair's top edge seen from above (x = 0.29, inside the cell [0.28, 0.32)): that cell
    holds tread points up to the edge only; a sample past them takes the level beyond."""
    def down(x, y):
        return np.where(x < 0.29, 0.15, 0.0)

    s = snapshot(lambda x, y: np.where(x < 0.32, 0.15, 0.0))  # the edge cell is all upper tread
    s.bound_u0, s.bound_u1 = np.zeros((N, N), np.float32), np.ones((N, N), np.float32)
    s.bound_v0, s.bound_v1 = s.bound_u0.copy(), s.bound_u1.copy()
    i = int((0.29 + 2.0) / RES)
    s.bound_u1[i, :] = 0.25  # points up to x = 0.29
    sampler = HeightSampler(GRID, fill=FillConfig(blur_sigma_m=0.0))  # the step itself
    for dx in (0.035, 0.055):  # the grid column x = 0.25 + dx lies in the edge cell, before / past the edge
        s.p_mb = np.array([dx, 0.0, 1.0])
        z = sampler.sample(s, 1.0).z
        assert z[8 * 8] == (np.float32(0.15) if dx < 0.04 else 0.0)  # column 8 is x = 0.25
        np.testing.assert_allclose(z, expected(down, 0.0, (dx, 0.0)), atol=1e-6)


def test_assumed_fraction_counts_the_samples_on_the_start_up_prior():
    s = snapshot(ramp)
    c = s.origin[0] + (np.arange(N) + 0.5) * RES
    gx, _ = np.meshgrid(c, c, indexing="ij")
    s.assumed = gx < 0.0  # the half behind the base holds only the prior
    s.raster = rasterize(s, FillConfig(), fill_window((N, N), (N // 2, N // 2), FillConfig(), RES))
    h = HeightSampler(GRID).sample(s, 1.0)
    assert h.valid_fraction == 1.0 and h.assumed_fraction == 0.5
    np.testing.assert_allclose(h.z, expected(ramp, 0.0), atol=0.02)  # the heights themselves are unchanged
    s.assumed = None
    s.raster = rasterize(s, FillConfig(), fill_window((N, N), (N // 2, N // 2), FillConfig(), RES))
    assert HeightSampler(GRID).sample(s, 1.0).assumed_fraction == 0.0


@pytest.mark.parametrize("rule", ["nearest", "min", "max"])
def test_holes_far_from_any_measurement_are_filled_but_not_valid(rule):
    """A stair edge's shadow (a hole a few cells wide) is filled from the cells beside it and
    counts as valid; the middle of a wide hole is filled from afar and does not."""
    res, cfg = 0.04, FillConfig(rule, neighbourhood_m=0.2, window_m=2.4)
    elev = np.zeros((100, 100))
    measured = np.ones((100, 100), dtype=bool)
    measured[40:44, :] = False  # a 16 cm shadow across the map
    measured[52:72, 10:90] = False  # 80 cm of unseen ground ahead of the base (row 50)
    filled, sup = fill_holes(elev, measured, (50, 50), cfg, res)
    assert np.isfinite(filled[20:80, 20:80]).all()
    assert sup[40:44, 20:80].all() and sup[52:57, 20:80].all() and sup[67:72, 20:80].all()
    assert not sup[57:67, 20:80].any()  # more than 5 cells (0.2 m) from every measured cell
    s = snapshot(lambda x, y: 0 * x)
    s.measured, s.supported = measured, sup
    s.raster = rasterize(s, cfg, fill_window((N, N), (N // 2, N // 2), cfg, RES))
    h = HeightSampler(GRID).sample(s, 1.0)
    pts = GRID.points()
    far = (pts[:, 0] + 2.0 > 57 * RES) & (pts[:, 0] + 2.0 < 67 * RES)  # the grid's rows in the unseen middle
    assert far.sum() > 0 and h.valid_fraction == 1.0 - far.mean()
