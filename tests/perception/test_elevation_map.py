"""Elevation map fusion on synthetic clouds with known heights."""
import numpy as np

from pimd.perception.elevation_map import ElevationMap, ElevationMapConfig

SENSOR = np.array([0.0, 0.0, 1.5])


def cloud(height, n=20000, seed=0, noise=0.01, r_min=0.4, r_max=1.9):
    """Points on the surface z = height(x, y) around the sensor, with z noise."""
    rng = np.random.default_rng(seed)
    r = np.sqrt(rng.uniform(r_min ** 2, r_max ** 2, n))
    a = rng.uniform(0, 2 * np.pi, n)
    x, y = r * np.cos(a), r * np.sin(a)
    return np.stack([x, y, height(x, y) + rng.normal(0, noise, n)], axis=1)


def cell_centres(m):
    cx = m.origin[0] + (np.arange(m.n) + 0.5) * m.res
    cy = m.origin[1] + (np.arange(m.n) + 0.5) * m.res
    return np.meshgrid(cx, cy, indexing="ij")


def test_flat_cloud_reaches_its_height_and_variance_shrinks():
    m = ElevationMap()
    st = m.update(cloud(lambda x, y: np.full_like(x, 0.2)), SENSOR, 0.0)
    v1 = np.median(m.variance[m.valid])
    for k in range(1, 6):
        st = m.update(cloud(lambda x, y: np.full_like(x, 0.2), seed=k), SENSOR, 0.1 * k)
    assert st.points_used > 15000 and st.outlier_cells < 50
    h = m.elevation[m.valid]
    assert m.valid.sum() > 4000
    assert abs(h.mean() - 0.2) < 0.002 and np.percentile(np.abs(h - 0.2), 95) < 0.02
    assert np.median(m.variance[m.valid]) < v1 / 3


def test_step_cloud_reaches_both_levels():
    def step(x, y):
        return np.where(x < 0.5, 0.0, 0.3)

    m = ElevationMap()
    for k in range(6):
        m.update(cloud(step, seed=k), SENSOR, 0.1 * k)
    gx, _ = cell_centres(m)
    low = m.valid & (gx < 0.5 - 0.1)
    high = m.valid & (gx > 0.5 + 0.1)
    assert low.sum() > 1000 and high.sum() > 500
    assert np.abs(m.elevation[low]).max() < 0.03 and np.abs(m.elevation[high] - 0.3).max() < 0.03


def test_outliers_are_gated_and_raise_the_cell_variance():
    m = ElevationMap()
    for k in range(5):
        m.update(cloud(lambda x, y: np.zeros_like(x), seed=k), SENSOR, 0.1 * k)
    pts = cloud(lambda x, y: np.zeros_like(x), seed=9)
    box = (np.abs(pts[:, 0] - 1.0) < 0.2) & (np.abs(pts[:, 1]) < 0.2)
    pts[box, 2] += 0.4  # something 0.4 m tall appears (a leg, a box): one frame is not enough
    before = m.variance.copy()
    st = m.update(pts, SENSOR, 0.6)
    gx, gy = cell_centres(m)
    inside = (np.abs(gx - 1.0) < 0.16) & (np.abs(gy) < 0.16) & m.valid
    assert st.outlier_cells > 50
    assert np.abs(m.elevation[inside]).max() < 0.02  # gated: the map keeps the ground
    # ... but trusts it less (the few cells that got no points this frame keep their variance)
    assert (m.variance[inside] > before[inside]).sum() >= 50 and (m.variance[inside] >= before[inside]).all()
    for k in range(6):  # it stays: the cells give in and take it over
        m.update(pts, SENSOR, 0.7 + 0.1 * k)
    assert np.median(m.elevation[inside & m.valid]) > 0.35


def test_variance_grows_with_time_while_moving_until_cells_are_invalid():
    cfg = ElevationMapConfig(time_variance=1e-3, max_variance=0.01)
    m = ElevationMap(cfg)
    m.update(cloud(lambda x, y: np.zeros_like(x)), SENSOR, 0.0)
    n0 = m.valid.sum()
    m.age(5.0, SENSOR + [0.5, 0.0, 0.0])
    assert m.valid.sum() == n0  # 5e-3 more: still valid
    m.age(20.0, SENSOR + [1.0, 0.0, 0.0])
    assert m.valid.sum() == 0


def test_a_sensor_standing_or_swaying_in_place_keeps_its_map():
    m = ElevationMap(ElevationMapConfig(time_variance=1e-3, max_variance=0.01))
    m.update(cloud(lambda x, y: np.zeros_like(x)), SENSOR, 0.0)
    n0, var0 = m.valid.sum(), m.variance.copy()
    for k in range(1, 600):  # 60 s at 10 Hz, swaying +-4 cm: 6e-2 m^2 of ageing if it counted
        m.age(0.1 * k, SENSOR + [0.04 * np.sin(k), 0.04 * np.cos(0.7 * k), 0.0])
    assert m.valid.sum() == n0 and np.array_equal(m.variance, var0)
    m.age(60.5, SENSOR + [0.3, 0.0, 0.0])  # it walks off: only the time since the last frame counts
    assert np.allclose(m.variance[m.valid], var0[m.valid] + 1e-3 * 0.6)


def test_shift_by_whole_cells_keeps_world_heights():
    m = ElevationMap()
    m.update(cloud(lambda x, y: 0.1 * x), SENSOR, 0.0)
    gx, gy = cell_centres(m)
    d = np.where(m.valid, np.hypot(gx - 1.0, gy), np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    world = (gx[i, j], gy[i, j])
    h = m.elevation[i, j]
    m.move_to(np.array([0.41, -0.13]))
    ii, jj = m.cell_of(np.array(world))
    assert m.valid[ii, jj] and m.elevation[ii, jj] == h
    assert np.isinf(m.variance[-10:, :]).all()  # the rows that came in on the +x side are empty
    m.move_to(np.array([50.0, 0.0]))  # farther than the map: everything forgotten
    assert not m.valid.any()


def test_drift_compensation_shifts_the_map_to_the_new_frame():
    def converged():
        m = ElevationMap(ElevationMapConfig(drift_gate_m=0.05, drift_max_m=0.1))
        for k in range(6):
            m.update(cloud(lambda x, y: np.zeros_like(x), seed=k, noise=0.005), SENSOR, 0.1 * k)
        return m

    raised = cloud(lambda x, y: np.full_like(x, 0.03), seed=7, noise=0.005)
    still = converged()
    assert still.update(raised, SENSOR, 0.7).drift_m == 0.0  # standing still: odometry does not drift
    m = converged()
    st = m.update(raised + [0.05, 0.0, 0.0], SENSOR + [0.05, 0.0, 0.0], 0.7)
    assert abs(st.drift_m - 0.03) < 0.003
    assert abs(np.median(m.elevation[m.valid]) - 0.03) < 0.003


def test_ground_filter_nonfinite_and_empty_input():
    m = ElevationMap()
    pts = cloud(lambda x, y: np.full_like(x, 1.2), n=1000)  # only 0.3 m below the sensor: not ground
    pts = np.vstack([pts, [[np.nan, 0.0, 0.0], [1.0, np.inf, 0.0]]])
    st = m.update(pts, SENSOR, 0.0)
    assert st.points_used == 0 and st.nonfinite_points == 2 and not m.valid.any()
    st = m.update(np.zeros((0, 3)), SENSOR, 0.1)
    assert st.points_in == 0 and st.cells_updated == 0


def test_cells_keep_the_extent_of_their_points():
    """A tread seen from above ends inside a cell (the riser below faces away): the cell's
    point extent says where; a fully covered cell spans nearly all of it."""
    edge = 0.51  # inside the cell [0.48, 0.52), one cell in x
    m = ElevationMap()
    for k in range(5):
        pts = cloud(lambda x, y: np.full_like(x, 0.3), n=60000, seed=k)
        m.update(pts[pts[:, 0] < edge], SENSOR, 0.1 * k)  # nothing seen beyond the edge
    i, j = m.cell_of(np.array([0.50, 0.0]))
    u0, u1, v0, v1 = m.bounds[:, i, j]
    assert 0.5 < u1 <= (edge - 0.48) / m.res + 0.01 and u0 < 0.1  # points up to the edge, three quarters in
    k, l = m.cell_of(np.array([-0.90, 0.0]))
    assert m.bounds[0, k, l] < 0.1 and m.bounds[1, k, l] > 0.9
    assert np.isnan(m.bounds[:, i + 1, j]).all()  # beyond: never seen
    m.move_to(np.array([0.2, 0.0]))  # the extent moves with the cells
    assert abs(m.bounds[1, i - 5, j] - u1) < 1e-12


def test_riser_points_spread_over_cells_give_one_edge_line():
    """Range noise spreads a riser's points over neighbouring cells; the edge line of each
    face cell is the pooled mean, not the part that fell into it."""
    rng = np.random.default_rng(1)
    m = ElevationMap()
    edge = 0.50
    n = 4000
    y = rng.uniform(-1.0, 1.0, n)
    z = rng.uniform(0.05, 0.25, n)
    riser = np.stack([edge + rng.normal(0, 0.02, n), y, z], axis=1)
    lo = cloud(lambda x, y: np.zeros_like(x))
    hi = cloud(lambda x, y: np.full_like(x, 0.3), seed=2)
    pts = np.vstack([lo[lo[:, 0] < edge], hi[hi[:, 0] >= edge], riser])
    for k in range(3):
        m.update(pts, SENSOR, 0.1 * k)
    face, fx, _ = m.faces()
    assert face.sum() > 40
    alone = m.face_x[face] / m.face_n[face]  # each cell alone: pulled toward its own centre
    assert np.percentile(np.abs(fx[face] - edge), 90) < 0.008 < 0.01 < np.percentile(np.abs(alone - edge), 90)


def riser_frame(dx=0.0, seed=0, n=20000):
    """A 0.3 m step up at x = 1 (tread points and riser points), everything moved by dx."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0.4, 1.8, n), rng.uniform(-0.8, 0.8, n)
    tread = np.stack([x, y, np.where(x < 1.0, 0.0, 0.3)], axis=1)
    k = n // 4
    riser = np.stack([np.full(k, 1.0) + rng.normal(0, 0.01, k), rng.uniform(-0.8, 0.8, k), rng.uniform(0, 0.3, k)], axis=1)
    return np.vstack([tread, riser]) + [dx, 0.0, 0.0]


def test_a_riser_seen_a_few_cm_off_measures_the_horizontal_drift():
    m = ElevationMap()
    for k in range(6):
        st = m.update(riser_frame(seed=k), SENSOR, 0.1 * k)
    assert st.shift_points > 50 and abs(st.shift_xy[0]) < 0.005  # consistent frames: no offset
    st = m.update(riser_frame(dx=0.03, seed=9), SENSOR, 0.6)  # the odometry slipped 3 cm along x
    assert st.shift_points > 50 and abs(st.shift_xy[0] - 0.03) < 0.01 and abs(st.shift_xy[1]) < 0.01


def test_range_noise_beyond_a_top_edge_does_not_extend_the_tread():
    """A tread ending at an edge seen from the lower side, with 2 cm range noise along the rays:
    the noise scatters its last points past the edge. Where the next cell away from the sensor
    holds no points, the extent's far side is pulled back by the noise, so the edge cell's
    extent stays near the edge; fully covered cells still span all of theirs."""
    edge = 1.21  # inside the cell [1.20, 1.24), 1.2 m below the sensor: rays at 45 degrees
    rng = np.random.default_rng(3)
    plain, compensated = ElevationMap(ElevationMapConfig(extent_noise_std=0.0)), ElevationMap()
    for k in range(10):
        pts = cloud(lambda x, y: np.full_like(x, 0.3), n=60000, seed=k, noise=0.0)
        pts = pts[pts[:, 0] < edge]
        ray = pts - SENSOR
        ray /= np.linalg.norm(ray, axis=1)[:, None]
        pts = pts + ray * rng.normal(0.0, 0.02, (len(pts), 1))
        for m in (plain, compensated):
            m.update(pts, SENSOR, 0.1 * k)
    i, j = compensated.cell_of(np.array([1.22, 0.0]))
    true_u1 = (edge - 1.20) / compensated.res
    assert plain.bounds[1, i, j] > true_u1 + 0.4  # the raw extent overshoots the edge by well over 1.5 cm
    assert compensated.bounds[1, i, j] < plain.bounds[1, i, j] - 0.2
    k, l = compensated.cell_of(np.array([-0.90, 0.0]))  # a fully covered cell spans nearly all of it
    assert compensated.bounds[0, k, l] < 0.1 and compensated.bounds[1, k, l] > 0.9


def test_a_seeded_prior_is_assumed_until_points_confirm_it():
    m = ElevationMap()
    m.seed(np.array([-0.7, -0.5]), np.array([0.7, 0.5]), 0.0, 0.002, 0.0)
    gx, gy = cell_centres(m)
    inside = (np.abs(gx) < 0.7 + m.res / 2) & (np.abs(gy) < 0.5 + m.res / 2)  # the cells the rectangle touches
    np.testing.assert_array_equal(m.assumed, inside)
    for k in range(3):  # the blind zone: r < 0.45
        m.update(cloud(lambda x, y: np.zeros_like(x), seed=k, r_min=0.45), SENSOR, 0.1 * k)
    seen = m.valid & ~inside
    assert seen.sum() > 2000 and not m.assumed[seen].any()
    near = np.hypot(gx, gy) < 0.4
    assert m.assumed[near].all()  # unseen: still the prior
    confirmed = inside & (np.hypot(gx, gy) > 0.55)
    assert confirmed.sum() > 200 and not m.assumed[confirmed].any()
    m.move_to(np.array([0.2, 0.0]))  # the flag moves with its cells
    gx2, gy2 = cell_centres(m)
    assert m.assumed[np.hypot(gx2, gy2) < 0.4].all() and not m.assumed[np.hypot(gx2, gy2) > 0.75].any()
    m.variance[:] = np.inf  # a cell no longer valid is not assumed either
    assert not m.assumed.any()
