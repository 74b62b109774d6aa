"""coordinator.world.obstacle_gaps: the polygon columns, computed for all points at once,
are the scalar _polygon_signed distances (inside, outside, on an edge, near a corner)."""

import math

import numpy as np

from coordinator.world import Polygon, World, _polygon_signed, obstacle_gaps

TRIANGLE = ((1.0, 0.0), (1.4, 0.0), (1.4, 0.3))
HEXAGON = tuple(
    (0.2 + 0.3 * math.cos(a), -0.1 + 0.3 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 7)[:-1]
)


def test_polygon_columns_match_the_scalar_distance():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-1.0, 2.0, size=(5000, 2))
    xy = np.vstack([xy, [[1.2, 0.0], [1.4, 0.3], [1.2, 0.1], [0.2, -0.1], [2.0, -1.0]]])
    radii = rng.uniform(0.05, 0.15, size=len(xy))
    world = World(polygons=(Polygon(TRIANGLE), Polygon(HEXAGON)))
    gaps = obstacle_gaps(world, xy, radii)
    for column, points in enumerate((TRIANGLE, HEXAGON)):
        expected = np.array([_polygon_signed(points, x, y)[0] for x, y in xy]) - radii
        assert np.max(np.abs(gaps[:, column] - expected)) < 1e-12
        assert np.any(expected < 0.0) and np.any(expected > 0.0)  # both sides were tried
    assert gaps[-5, 0] == -radii[-5]  # on an edge: distance 0
