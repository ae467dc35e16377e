import numpy as np

from pimd.train.tiles import HeightMap


def numpy_height(hm: HeightMap, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The lookup written as numpy passes: the reference the compiled loop must equal exactly."""
    ix = np.floor((x - hm.x0) / hm.res)
    iy = np.floor((y - hm.y0) / hm.res)
    nx, ny = hm.data.shape
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    z = hm.data[np.clip(np.nan_to_num(ix), 0, nx - 1).astype(np.int64), np.clip(np.nan_to_num(iy), 0, ny - 1).astype(np.int64)]
    return np.where(inside, z, np.float32(0.0))


def test_compiled_lookup_equals_numpy_on_and_off_the_raster():
    rng = np.random.default_rng(4)
    hm = HeightMap((-3.0, -2.0), 0.05, rng.uniform(-0.5, 1.5, (120, 80)))
    x = rng.uniform(-4.0, 4.0, (64, 96))  # the raster spans x -3..3, y -2..2: about a quarter falls off it
    y = rng.uniform(-3.0, 3.0, (64, 96))
    x[0, :5] = [np.nan, np.inf, -np.inf, 1e300, -3.0]  # a cell's lower edge is inside
    x[0, 5:8] = 0.0
    y[0, 5:8] = [np.nan, 2.0, 1.9999]  # the upper edge is outside
    got = hm.height(x, y)
    assert got.dtype == np.float32 and got.shape == x.shape
    assert np.array_equal(got, numpy_height(hm, x, y))
    assert (got == 0).mean() > 0.2 and got[0, 0] == got[0, 5] == got[0, 6] == 0.0
    assert got[0, 7] == hm.data[60, 79]
    q = x[:, 0].copy()  # strided views and 1-D arrays read the same
    assert np.array_equal(hm.height(x[:, 0], y[:, 0]), numpy_height(hm, q, y[:, 0]))


def numpy_around(hm, base, yaw, points, offset, radius):
    """The env's height sampling as numpy passes: turn the shifted grid by yaw about each base, look up,
    and take the max with the 4 neighbours at the episode's dilation radius."""
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    px, py = points[None, :, 0] + offset[:, :1], points[None, :, 1] + offset[:, 1:]
    x = base[:, :1] + c * px - s * py
    y = base[:, 1:2] + s * px + c * py
    z = numpy_height(hm, x, y)
    r = radius[:, None]
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        z = np.where(r > 0, np.maximum(z, numpy_height(hm, x + dx * r, y + dy * r)), z)
    return z


def test_grid_sampling_around_bases_equals_numpy():
    rng = np.random.default_rng(5)
    hm = HeightMap((-3.0, -2.0), 0.05, rng.uniform(-0.5, 1.5, (120, 80)))
    n, points = 40, rng.uniform(-0.8, 0.8, (96, 2))
    base = np.c_[rng.uniform(-3.5, 3.5, n), rng.uniform(-2.5, 2.5, n), rng.uniform(0.5, 1.0, n)]  # some off the raster
    yaw, offset = rng.uniform(-np.pi, np.pi, n), rng.uniform(-0.03, 0.03, (n, 2))
    radius = rng.uniform(0.0, 0.04, n) * (rng.random(n) < 0.5)
    got = hm.around(base, yaw, points, offset, radius)
    assert got.dtype == np.float32 and got.shape == (n, 96)
    assert np.array_equal(got, numpy_around(hm, base, yaw, points, offset, radius))
    assert np.array_equal(hm.around(base, yaw, points), numpy_around(hm, base, yaw, points, np.zeros((n, 2)), np.zeros(n)))
    dilated = radius > 0
    assert np.all(got[dilated] >= hm.around(base, yaw, points, offset)[dilated])  # the max only raises cells
    assert (got[dilated] > hm.around(base, yaw, points, offset)[dilated]).any()
