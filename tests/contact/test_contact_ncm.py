import numpy as np
import pytest
from contact_brute import random_area, random_convex_polygon, seeds, vertex_forces_exist
from hypothesis import given, settings
from hypothesis import strategies as st

from predyn.envs.contact import (
    ContactArea,
    InfeasibleContact,
    friction_constraint,
    ncm_constraint,
    ncm_point,
    shift_wrench,
    torsion_constraint,
    torsion_radius,
)
from predyn.envs.contact.ncm import polygon_signed_distance


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_ncm_point_moment_is_normal(seed):
    """Eq. 7.6.2 against the definition: about the NCM point the moment is along e3."""
    rng = np.random.default_rng(seed)
    area = random_area(rng)
    local = rng.normal(size=6)
    local[2] = abs(local[2]) + 0.1
    wrench = area.to_world(local)
    v = ncm_point(area, wrench)
    assert abs((v - area.center) @ area.e3) < 1e-12
    moment_at_v = shift_wrench(wrench, area.center, v)[3:]
    np.testing.assert_allclose(np.cross(moment_at_v, area.e3), 0.0, atol=1e-10)


def test_ncm_point_undefined_without_compression():
    area = ContactArea.rectangle((0, 0, 0), (0.2, 0.1))
    with pytest.raises(InfeasibleContact):
        ncm_point(area, np.array([0, 0, -1.0, 0, 0, 0]))
    assert not ncm_constraint(area, np.array([0, 0, -1.0, 0, 0, 0])).satisfied


@settings(max_examples=150, deadline=None)
@given(seeds, st.floats(min_value=-1.0, max_value=1.0))
def test_theorem_7_1_ncm_constraint_iff_vertex_forces_exist(seed, f3_sign):
    """Theorem 7.1: NCM constraint <=> non-adhesive distributed (corner) forces produce it."""
    rng = np.random.default_rng(seed)
    area = random_area(rng)
    local = rng.normal(size=6)
    local[2] = abs(local[2]) * (1.0 if f3_sign > -0.8 else -1.0) + 1e-3
    v = rng.uniform(-0.15, 0.15, 2)  # candidate NCM point, in or out of the polygon
    local[3], local[4] = v[1] * local[2], -v[0] * local[2]
    check = ncm_constraint(area, area.to_world(local), tol=0.0)
    if np.isfinite(check.signed_distance) and abs(check.signed_distance) < 1e-7:
        return  # on the boundary: both answers are within round-off
    assert check.satisfied == vertex_forces_exist(area, local)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_signed_distance_against_dense_boundary_sampling(seed):
    rng = np.random.default_rng(seed)
    area = random_area(rng)
    verts = area.vertices
    boundary = np.vstack(
        [
            a + np.linspace(0, 1, 2000)[:, None] * (b - a)
            for a, b in zip(verts, np.roll(verts, -1, 0), strict=True)
        ]
    )
    for _ in range(5):
        p = rng.uniform(-0.25, 0.25, 2)
        brute = np.min(np.linalg.norm(boundary - p, axis=1))
        sign = 1.0 if area.contains(p) else -1.0
        assert polygon_signed_distance(area, p) == pytest.approx(sign * brute, abs=2e-4)


def _ray_exit(area, v, u):
    rate = area.edge_normals @ u
    slack = area.edge_normals @ v - area.edge_offsets
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rate < 0, slack / -rate, np.inf)
    return float(np.min(t))


def _half_chord(area, v, t):
    u = np.array([np.cos(t), np.sin(t)])
    return min(_ray_exit(area, v, u), _ray_exit(area, v, -u))


def _brute_radius(area, v, n_dir=2000, rounds=6):
    """Grid search over directions, then repeated zooms around the five best directions.

    The half chord is a minimum of two ray exits, so its maximum can sit on a sharp kink; each
    zoom narrows the window a hundredfold until the grid resolves it.
    """
    grid = np.linspace(0, np.pi, n_dir, endpoint=False)
    values = np.array([_half_chord(area, v, t) for t in grid])
    best = float(values.max())
    for t0 in grid[np.argsort(values)[-5:]]:
        centre, half_width = t0, np.pi / n_dir
        for _ in range(rounds):
            ts = np.linspace(centre - half_width, centre + half_width, 201)
            vals = np.array([_half_chord(area, v, t) for t in ts])
            centre, half_width = ts[int(np.argmax(vals))], half_width / 100.0
            best = max(best, float(vals.max()))
    return best


@settings(max_examples=25, deadline=None)
@given(seeds)
def test_torsion_radius_against_brute_force_chord_search(seed):
    """R of eq. 7.8.6 (figs. 7.11-7.16): half the longest chord with the point as midpoint."""
    rng = np.random.default_rng(seed)
    verts = random_convex_polygon(rng, int(rng.integers(3, 8)), 0.15)
    area = ContactArea.polygon(verts, (0, 0, 0), (0, 0, 1), (1, 0, 0), 0.8)
    lam = rng.dirichlet(np.ones(len(area.vertices)))
    v = lam @ area.vertices
    exact = torsion_radius(area, v)
    brute = _brute_radius(area, v)
    assert exact >= brute - 1e-9  # the brute force only samples directions
    assert exact - brute <= 1e-4 * exact + 1e-9


def test_torsion_radius_special_points():
    rect = ContactArea.rectangle((0, 0, 0), (0.25, 0.1))
    assert torsion_radius(rect, np.zeros(2)) == pytest.approx(np.hypot(0.125, 0.05))
    assert torsion_radius(rect, np.array([0.125, 0.05])) == pytest.approx(0.0, abs=1e-12)
    assert torsion_radius(rect, np.array([0.0, 0.05])) == pytest.approx(0.125)
    assert torsion_radius(rect, np.array([1.0, 0.0])) == 0.0


@settings(max_examples=60, deadline=None)
@given(seeds)
def test_torsion_normal_moment_is_the_moment_about_the_ncm_point(seed):
    rng = np.random.default_rng(seed)
    area = random_area(rng)
    local = rng.normal(size=6)
    local[2] = abs(local[2]) + 0.5
    wrench = area.to_world(local)
    check = torsion_constraint(area, wrench)
    moment_at_v = shift_wrench(wrench, area.center, ncm_point(area, wrench))[3:]
    assert check.normal_moment == pytest.approx(moment_at_v @ area.e3, abs=1e-10)


@settings(max_examples=100, deadline=None)
@given(seeds)
def test_friction_pyramid_is_inscribed_in_the_cone(seed):
    rng = np.random.default_rng(seed)
    area = random_area(rng, mu=float(rng.uniform(0.2, 1.5)))
    local = np.zeros(6)
    local[2] = 1.0
    angle = rng.uniform(0, 2 * np.pi)
    ratio = rng.uniform(0, 1.2) * area.mu
    local[:2] = ratio * np.array([np.cos(angle), np.sin(angle)])
    check = friction_constraint(area, area.to_world(local))
    assert check.ratio == pytest.approx(ratio)
    assert check.cone_satisfied == (ratio <= area.mu + 1e-9)
    if check.pyramid_satisfied:
        assert check.cone_satisfied
    if ratio <= area.mu * np.cos(np.pi / area.friction_faces) - 1e-9:
        assert check.pyramid_satisfied
