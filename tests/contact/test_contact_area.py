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
