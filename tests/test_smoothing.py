"""The Bézier smoother (thesis 3.2.9): C1 joints, the curvature limit, exact endpoints,
checked with curvature from finite differences of the sampled curve (not `curvature`)."""

import jax
import numpy as np
import pytest

from uavjax.plan import smoothing as smoother
from uavjax.plan.smoothing import bezier, control_points

smooth = jax.jit(smoother.smooth)  # compiled once per shape, not op by op
positions = jax.jit(smoother.positions, static_argnums=1)

GENTLE = np.array([[0.0, 0.0], [30.0, 0.0], [60.0, 1.5], [90.0, 4.0], [120.0, 4.5], [150.0, 4.5], [180.0, 3.0]])


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _fd_curvature(points: np.ndarray) -> np.ndarray:
    """Curvature of the circle through each three consecutive points."""
    a, b, c = points[:-2], points[1:-1], points[2:]
    ab, bc, ca = (np.linalg.norm(x, axis=1) for x in (b - a, c - b, a - c))
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    return 2 * cross / (ab * bc * ca)


def test_curvature_meets_the_limit_and_is_tight():
    s = smooth(GENTLE, 1.0, 10.0)
    assert not np.asarray(s.capped).any()
    cps = np.asarray(control_points(s.waypoints, s.d))
    u = np.linspace(0, 1, 20001)
    for k in range(1, len(GENTLE) - 1):
        kappa = _fd_curvature(np.asarray(bezier(*cps[k], u)))
        limit = float(s.kappa_max[k])
        assert kappa.max() <= limit * (1 + 1e-4)
        assert kappa.max() >= limit * (1 - 1e-3)  # the smallest admissible arc: the limit is reached
        np.testing.assert_allclose(limit, 10.0 / np.mean([np.linalg.norm(GENTLE[k] - GENTLE[k - 1]),
                                                          np.linalg.norm(GENTLE[k + 1] - GENTLE[k])]) ** 2)


def test_joints_are_c1_and_endpoints_exact():
    s = smooth(GENTLE, 1.0, 10.0)
    cps = np.asarray(control_points(s.waypoints, s.d))
    for k in range(1, len(GENTLE) - 1):
        p0, p1, p2, p3 = cps[k]
        incoming = (GENTLE[k] - GENTLE[k - 1]) / np.linalg.norm(GENTLE[k] - GENTLE[k - 1])
        outgoing = (GENTLE[k + 1] - GENTLE[k]) / np.linalg.norm(GENTLE[k + 1] - GENTLE[k])
        # the arc starts and ends on the lines (C0) along them (C1): B'(0) = 3 (P1 - P0), B'(1) = 3 (P3 - P2)
        np.testing.assert_allclose(_cross(p0 - GENTLE[k - 1], incoming), 0, atol=1e-9)
        np.testing.assert_allclose(_cross(p3 - GENTLE[k], outgoing), 0, atol=1e-9)
        np.testing.assert_allclose((p1 - p0) / np.linalg.norm(p1 - p0), incoming, atol=1e-12)
        np.testing.assert_allclose((p3 - p2) / np.linalg.norm(p3 - p2), outgoing, atol=1e-12)
    path = np.asarray(positions(s, 200))
    np.testing.assert_array_equal(path[0], GENTLE[0])
    np.testing.assert_array_equal(path[-1], GENTLE[-1])
    # no jump anywhere, and the heading turns smoothly (no corner left)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert step.max() < 30.0 / 200 * 1.5
    heading = np.unwrap(np.arctan2(*np.diff(path, axis=0).T[::-1]))
    assert np.abs(np.diff(heading)).max() < 2e-3
    # the straight parts keep the flown timing: at t = k + 1/2 the point is the segment's middle
    middle = path[100::200]
    straight = [k for k in range(len(GENTLE) - 1) if s.d[k] < 15 and s.d[k + 1] < 15]
    np.testing.assert_allclose(middle[straight], (GENTLE[:-1][straight] + GENTLE[1:][straight]) / 2, atol=1e-9)


def test_a_turn_too_sharp_is_reported():
    square = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 30.0]])
    s = smooth(square, 1.0, 10.0)
    assert np.asarray(s.capped).tolist() == [False, True, False]
    assert float(s.d[1]) == pytest.approx(15.0)


def test_straight_path_is_left_alone():
    line = np.array([[0.0, 0.0], [30.0, 0.0], [60.0, 0.0], [60.0, 0.0]])  # ends hovering
    s = smooth(line, 1.0, 10.0)
    np.testing.assert_array_equal(np.asarray(s.d), 0)
    path = np.asarray(positions(s, 4))
    np.testing.assert_allclose(path[:9, 0], np.arange(9) * 7.5)
