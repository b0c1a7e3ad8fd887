import numpy as np
import pytest

from predyn.envs.contact import ContactArea, InvalidContactArea


def test_rectangle_frame_and_corners():
    foot = ContactArea.rectangle(center=(1.0, 2.0, 0.5), size=(0.25, 0.1), mu=0.8)
    np.testing.assert_allclose(foot.center, [1.0, 2.0, 0.5])
    np.testing.assert_allclose(foot.e2, np.cross(foot.e3, foot.e1))
    np.testing.assert_allclose(foot.rotation @ foot.rotation.T, np.eye(3), atol=1e-15)
    assert foot.area == pytest.approx(0.025)
    corners = foot.world_vertices()
    np.testing.assert_allclose(corners[:, 0].max() - corners[:, 0].min(), 0.25)
    np.testing.assert_allclose(corners[:, 1].max() - corners[:, 1].min(), 0.1)
    assert foot.max_vertex_distance == pytest.approx(np.hypot(0.125, 0.05))
    assert foot.gyration_radius == pytest.approx(np.sqrt((0.25**2 + 0.1**2) / 12.0))


def test_polygon_is_recentred_on_its_centroid_and_made_ccw():
    clockwise = [(0.0, 0.0), (0.0, 0.2), (0.3, 0.2), (0.3, 0.0)]
    area = ContactArea.polygon(clockwise, (0, 0, 1.0), (0, 0, 1), (1, 0, 0), 0.5)
    np.testing.assert_allclose(area.center, [0.15, 0.1, 1.0])
    v, w = area.vertices, np.roll(area.vertices, -1, axis=0)
    assert np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1]) > 0
    np.testing.assert_allclose(area.vertices.mean(axis=0), 0.0, atol=1e-15)


@pytest.mark.parametrize(
    ("vertices", "normal", "axis", "mu", "match"),
    [
        ([(0, 0), (1, 0)], (0, 0, 1), (1, 0, 0), 0.5, ">= 3 vertices"),
        ([(0, 0), (1, 0), (2, 0)], (0, 0, 1), (1, 0, 0), 0.5, "zero area"),
        ([(0, 0), (1, 1), (2, 2), (3, 3)], (0, 0, 1), (1, 0, 0), 0.5, "zero area"),
        ([(0, 0), (2, 0), (1, 0.2), (1, 1.5), (0, 1)], (0, 0, 1), (1, 0, 0), 0.5, "convex"),
        ([(0, 0), (1, 1), (1, 0), (0, 1)], (0, 0, 1), (1, 0, 0), 0.5, "convex|zero area"),
        ([(0, 0), (1, 0), (2, 0), (1, 1)], (0, 0, 1), (1, 0, 0), 0.5, "convex"),
        ([(0, 0), (1, 0), (1, 0), (0, 1)], (0, 0, 1), (1, 0, 0), 0.5, "repeated"),
        ([(0, 0), (1, 0), (0, 1)], (0, 0, 2), (1, 0, 0), 0.5, "unit"),
        ([(0, 0), (1, 0), (0, 1)], (0, 0, 0), (1, 0, 0), 0.5, "unit"),
        ([(0, 0), (1, 0), (0, 1)], (0, 0, 1), (1, 0, 1), 0.5, "unit|plane"),
        ([(0, 0), (1, 0), (0, 1)], (0, 0, 1), (0, 0, 1), 0.5, "plane"),
        ([(0, 0), (1, 0), (0, 1)], (0, 0, 1), (1, 0, 0), 0.0, "mu"),
        ([(0, 0), (1, 0), (0, np.nan)], (0, 0, 1), (1, 0, 0), 0.5, "finite"),
    ],
)
def test_invalid_areas_are_rejected(vertices, normal, axis, mu, match):
    with pytest.raises(InvalidContactArea, match=match):
        ContactArea.polygon(vertices, (0, 0, 0), normal, axis, mu)


def test_invalid_area_is_a_value_error():
    assert issubclass(InvalidContactArea, ValueError)
    with pytest.raises(ValueError):
        ContactArea.rectangle((0, 0, 0), (0.0, 0.1))


def test_wrench_frame_round_trip():
    rng = np.random.default_rng(1)
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    axis = np.cross(normal, [1.0, 0.0, 0.0])
    axis /= np.linalg.norm(axis)
    area = ContactArea.rectangle((0, 0, 0), (0.2, 0.1), normal=normal, axis=axis)
    w = rng.normal(size=6)
    np.testing.assert_allclose(area.to_world(area.to_local(w)), w, atol=1e-14)
    assert area.to_local(np.r_[normal, 0, 0, 0])[2] == pytest.approx(1.0)


def _random_area(rng):
    normal = rng.normal(size=3)
    normal /= np.linalg.norm(normal)
    axis = np.cross(normal, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 5))
    radii = rng.uniform(0.05, 0.15, 5)
    vertices = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    try:
        return ContactArea.polygon(vertices, rng.normal(size=3), normal, axis, rng.uniform(0.3, 1))
    except InvalidContactArea:  # a reflex corner: use the rectangle
        return ContactArea.rectangle(rng.normal(size=3), (0.2, 0.1), normal, axis, 0.6)


def test_cone_generators_are_the_extreme_rays_of_the_constraints():
    """Every generator satisfies the linear constraints with >= 5 of them tight (an extreme
    ray of a cone in R^6), and every wrench the constraints allow is a non-negative
    combination of the generators (the two descriptions are one cone)."""
    from scipy.optimize import nnls

    rng = np.random.default_rng(4)
    for _ in range(5):
        area = _random_area(rng)
        rays = area.cone_generators
        assert rays.shape == (len(area.vertices) * area.friction_faces * 2, 6)
        rows = area.constraint_matrix @ rays.T  # (k, g)
        assert rows.min() >= -1e-12
        assert np.all((np.abs(rows) < 1e-12).sum(axis=0) >= 5)
        found = 0
        while found < 100:
            w = rng.normal(size=6) * [0.5, 0.5, 0.0, 0.1, 0.1, 0.1]
            w[2] = 1.0
            if np.all(area.constraint_matrix @ w >= 0.0):
                found += 1
                _, residual = nnls(rays.T, w)
                assert residual < 1e-9


def test_placed_area_equals_the_area_built_there():
    shape = ContactArea.rectangle((0, 0, 0), (0.25, 0.1), mu=0.7, name="sole")
    assert shape.constraint_matrix is not None and shape.cone_generators is not None
    axis = np.array([np.cos(0.3), np.sin(0.3), 0.0])
    moved = shape.placed((1.0, -0.5, 0.02), axis, (0.0, 0.0, 1.0))
    built = ContactArea.rectangle((1.0, -0.5, 0.02), (0.25, 0.1), axis=axis, mu=0.7)
    for name in ("center", "e1", "e2", "e3", "vertices", "rotation", "constraint_matrix"):
        np.testing.assert_allclose(getattr(moved, name), getattr(built, name), atol=1e-15)
    assert moved.shape_key == built.shape_key and moved.name == "sole"
    assert moved.constraint_matrix is shape.constraint_matrix  # shared, not recomputed
    np.testing.assert_allclose(moved.world_vertices(), built.world_vertices(), atol=1e-15)
    with pytest.raises(InvalidContactArea, match="orthonormal"):
        shape.placed((0, 0, 0), (1.0, 0.0, 0.1), (0.0, 0.0, 1.0))
    with pytest.raises(InvalidContactArea, match="finite"):
        shape.placed((0, np.nan, 0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
