"""Analytic terrain heights against MuJoCo ray casts on the compiled world."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pimd.drivers.mujoco_world import TERRAIN_GROUP, build_world, bundled_model
from pimd.errors import ConfigError
from pimd.perception.scripted_motion import hall
from pimd.terrain import START, TERRAIN_NAMES, Box, Terrain, make_terrain

TOP = 20.0


def ray_heights(model: mujoco.MjModel, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    groups = np.zeros(6, dtype=np.uint8)
    groups[TERRAIN_GROUP] = 1
    geomid = np.zeros(1, dtype=np.int32)
    down = np.array([0.0, 0.0, -1.0])
    out = np.empty(len(x))
    for i, (px, py) in enumerate(zip(x, y)):
        dist = mujoco.mj_ray(model, data, np.array([px, py, TOP]), down, groups, 1, -1, geomid)
        assert dist >= 0, f"ray at ({px}, {py}) hit nothing"
        assert model.geom(geomid[0]).name.startswith("terrain_")
        out[i] = TOP - dist
    return out


def probe_points(terrain: Terrain, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Random points over the course plus points just either side of every box edge."""
    x_end = max((b.center[0] + b.half_size[0] + 1.0 for b in terrain.boxes), default=3.0)
    xs = [rng.uniform(-2.0, x_end, 300)]
    ys = [rng.uniform(-2.0, 2.0, 300)]
    for b in terrain.boxes:
        corners = b.xz_corners()[:, 0]
        for edge in (corners.min(), corners.max()):
            for off in (-1e-4, 1e-4, -0.01, 0.01):
                xs.append(np.full(2, edge + off))
                ys.append(rng.uniform(-1.4, 1.4, 2))
        # just inside and outside the side walls in y
        for sy in (-1, 1):
            xs.append(np.full(2, b.center[0]))
            ys.append(sy * (b.half_size[1] + np.array([-1e-4, 1e-4])))
    return np.concatenate(xs), np.concatenate(ys)


@pytest.mark.parametrize("name", TERRAIN_NAMES)
def test_heights_equal_ray_casts(name: str) -> None:
    terrain = make_terrain(name)
    model = build_world(bundled_model("h1"), terrain)
    x, y = probe_points(terrain, np.random.default_rng(7))
    expected = ray_heights(model, x, y)
    got = terrain.height(x, y)
    worst = int(np.argmax(np.abs(got - expected)))
    assert np.abs(got - expected).max() < 1e-6, (x[worst], y[worst], got[worst], expected[worst])


def test_height_broadcasts_and_keeps_shape() -> None:
    terrain = make_terrain("stairs_up")
    grid_x, grid_y = np.meshgrid(np.linspace(0, 5, 7), np.linspace(-1, 1, 3))
    h = terrain.height(grid_x, grid_y)
    assert h.shape == (3, 7)
    assert terrain.height(2.0, 0.0).shape == ()
    assert np.all(terrain.height(np.linspace(1.0, 2.0, 5), 0.0) >= 0)


def test_course_shapes() -> None:
    up = make_terrain("stairs_up")
    x = START + 0.15 + 0.3 * np.arange(7)  # middle of each tread
    assert np.allclose(up.height(x, 0.0), 0.15 * np.arange(1, 8))
    assert up.height(START - 0.01, 0.0) == 0.0 and np.isclose(up.height(START + 2.8, 0.0), 1.2)  # 8 steps: 1.2 m
    assert np.isclose(make_terrain("stairs_up", rise=0.1, steps=6).height(START + 2.8, 0.0), 0.6)
    down = make_terrain("stairs_down")
    assert np.isclose(down.height(0.0, 0.0), 1.2) and down.height(START + 2.8, 0.0) == 0.0
    assert np.isclose(make_terrain("platform").height(START + 0.8, 0.0), 0.4)
    gap = make_terrain("gap")
    assert np.isclose(gap.height(0.0, 0.0), 0.4) and gap.height(START + 0.15, 0.0) == 0.0
    assert np.isclose(gap.height(START + 0.4, 0.0), 0.4)
    slope = make_terrain("slope")
    assert np.isclose(slope.height(START + 1.0, 0.0), math.tan(math.radians(15)))
    assert np.isclose(slope.height(START + 2.8, 0.0), 0.5)
    for name in TERRAIN_NAMES:
        t = make_terrain(name)
        assert all(b.half_size[1] >= 1.0 for b in t.boxes)  # >= 2 m wide
        first = min((b.xz_corners()[:, 0].min() for b in t.boxes if b.center[0] > 0.5), default=START)
        assert 1.8 <= first <= 2.4, (name, first)  # beyond the perceptive robot's blind start (a gap: its far side)


def test_gap_is_deep_enough_for_a_foot() -> None:
    gap = make_terrain("gap")
    assert gap.height(START + 0.15, 0.0) == 0.0  # floor at the bottom, 0.4 m below the slabs
    mixed = make_terrain("mixed")
    xs = np.linspace(0, 16, 3201)
    h = mixed.height(xs, 0.0)
    pits = xs[(h == 0.0) & (xs > 3) & (xs < 6)]
    assert pits.size and np.isclose(pits.max() - pits.min(), 0.3, atol=0.01)


@pytest.mark.parametrize("name", TERRAIN_NAMES)
def test_hall_walls_stand_clear_of_the_course(name: str) -> None:
    """Perceptive emulation puts each course in a hall; along its centre line the hall must add
    nothing but its end walls, outside the course (the mixed course runs to 16.2 m)."""
    course = make_terrain(name)
    far = max([float(b.xz_corners()[:, 0].max()) for b in course.boxes], default=0.0)
    xs = np.linspace(-4.9, max(far, 14.0) + 0.9, 4001)
    np.testing.assert_array_equal(hall(course).height(xs, 0.0), course.height(xs, 0.0))
    assert hall(course).height(max(far, 14.0) + 1.05, 0.0) == 3.0  # the far wall is still there


def test_unknown_name_and_parameter() -> None:
    with pytest.raises(ConfigError, match=r"unknown terrain 'lava' \(known: flat, stairs_up"):
        make_terrain("lava")
    with pytest.raises(ConfigError, match=r"terrain 'stairs_up': unknown parameter 'height' \(known: rise"):
        make_terrain("stairs_up", height=0.2)
    with pytest.raises(ConfigError, match="parameter 'rise' must be a positive number"):
        make_terrain("stairs_up", rise=-0.1)
    with pytest.raises(ConfigError, match="'steps' must be an integer"):
        make_terrain("stairs_down", steps=2.5)
    with pytest.raises(ConfigError, match="unknown parameter 'x'"):
        make_terrain("flat", x=1)
    with pytest.raises(ConfigError, match="half_size must be positive"):
        Box((0, 0, 0), (1, 1, 0))
