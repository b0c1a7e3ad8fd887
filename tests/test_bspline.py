"""B-spline basis matrices against finite differences and the convex-hull property."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from predyn.optim.bspline import SplineGrid


def test_partition_of_unity_and_end_values():
    grid = SplineGrid(n_control=8, duration=1.3, n_nodes=21)
    np.testing.assert_allclose(grid.b0.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(grid.b1.sum(axis=1), 0.0, atol=1e-9)
    assert grid.b0[0, 0] == 1.0 and grid.b0[-1, -1] == 1.0  # clamped: ends at the end points


def test_derivatives_against_finite_differences():
    grid = SplineGrid(n_control=7, duration=2.0, n_nodes=11)
    rng = np.random.default_rng(0)
    control = rng.normal(size=(7, 3))
    t = np.linspace(0.05, 1.95, 9)
    h = 1e-6
    value = lambda s: grid.basis(s) @ control  # noqa: E731
    fd1 = (value(t + h) - value(t - h)) / (2 * h)
    np.testing.assert_allclose(grid.basis(t, 1) @ control, fd1, rtol=1e-6, atol=1e-6)
    slope = lambda s: grid.basis(s, 1) @ control  # noqa: E731
    fd2 = (slope(t + h) - slope(t - h)) / (2 * h)
    np.testing.assert_allclose(grid.basis(t, 2) @ control, fd2, rtol=1e-5, atol=1e-4)
    # The last node's derivatives are the left limits.
    end = grid.duration
    np.testing.assert_allclose(grid.b1[-1] @ control, slope(np.array([end - 1e-9]))[0], atol=1e-5)


@settings(max_examples=30, deadline=None)
@given(st.integers(4, 12), st.lists(st.floats(-3, 3), min_size=12, max_size=12))
def test_profile_stays_in_the_hull_of_its_control_points(n_control, values):
    grid = SplineGrid(n_control=n_control, duration=1.0, n_nodes=5)
    control = np.array(values[:n_control])
    dense = grid.basis(np.linspace(0, 1, 400)) @ control
    assert dense.min() >= control.min() - 1e-12 and dense.max() <= control.max() + 1e-12


def test_static_ends_from_three_equal_control_points():
    grid = SplineGrid(n_control=8, duration=1.0, n_nodes=9)
    control = np.array([1.0, 1.0, 1.0, 2.0, -1.0, 0.5, 0.5, 0.5])
    assert abs(grid.b1[0] @ control) < 1e-12 and abs(grid.b2[0] @ control) < 1e-9
    assert abs(grid.b1[-1] @ control) < 1e-9 and abs(grid.b2[-1] @ control) < 1e-6


def test_fit_reproduces_a_spline():
    grid = SplineGrid(n_control=6, duration=1.0, n_nodes=30)
    control = np.random.default_rng(1).normal(size=(6, 2))
    np.testing.assert_allclose(grid.fit(grid.b0 @ control), control, atol=1e-10)
