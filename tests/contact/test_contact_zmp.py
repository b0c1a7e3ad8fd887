import numpy as np
import pytest
from contact_brute import brute_repartition_exists, seeds
from hypothesis import example, given, settings

from predyn.envs.contact import (
    ContactArea,
    NonCoplanarAreas,
    ncm_constraint,
    ncm_point,
    repartition,
    shift_wrench,
    zmp,
    zmp_constraint,
    zmp_margins,
    zmp_partition,
)


def _feet(rng, gap=0.0):
    """Two separated (non-overlapping) horizontal rectangles on the ground."""
    left = ContactArea.rectangle((0.0, 0.12, 0.0), (0.25, 0.1), mu=0.8)
    dx = rng.uniform(0.3, 0.8) + gap
    right = ContactArea.rectangle((dx, rng.uniform(-0.3, 0.0), 0.0), (0.25, 0.1), mu=0.8)
    return [left, right]


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_zmp_definition(seed):
    """The IGE moment about the ZMP is normal to the plane (sec. 3.2)."""
    rng = np.random.default_rng(seed)
    areas = _feet(rng)
    ige = rng.normal(size=6) * [50, 50, 100, 50, 50, 10] + [0, 0, -700, 0, 0, 0]
    about = rng.normal(size=3)
    z = zmp(ige, about, areas)
    assert abs(z[2]) < 1e-12
    np.testing.assert_allclose(shift_wrench(ige, about, z)[3:5], 0.0, atol=1e-9)


def test_zmp_needs_coplanar_areas():
    a = ContactArea.rectangle((0, 0, 0), (0.2, 0.1))
    b = ContactArea.rectangle((0.5, 0, 0.2), (0.2, 0.1))
    with pytest.raises(NonCoplanarAreas):
        zmp(np.array([0, 0, -1.0, 0, 0, 0]), (0, 0, 1), [a, b])


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_single_area_zmp_is_the_ncm_point(seed):
    """With one area the ZMP of the IGE wrench is the NCM point of the contact wrench."""
    rng = np.random.default_rng(seed)
    area = ContactArea.rectangle(rng.normal(size=3) * [1, 1, 0], (0.25, 0.1), mu=0.8)
    ige = rng.normal(size=6) * [20, 20, 50, 30, 30, 5] + [0, 0, -700, 0, 0, 0]
    about = area.center + rng.normal(size=3)
    contact = -shift_wrench(ige, about, area.center)
    np.testing.assert_allclose(zmp(ige, about, [area]), ncm_point(area, contact), atol=1e-12)
    assert zmp_constraint(ige, about, [area]).satisfied == ncm_constraint(area, contact).satisfied


def _feasible_contact_wrenches(rng, areas):
    """Random NCM-feasible wrenches: non-negative forces at random interior points."""
    wrenches = []
    for area in areas:
        lam = rng.dirichlet(np.ones(len(area.vertices)))
        v = lam @ area.vertices
        f3 = rng.uniform(50, 500)
        local = np.array([*rng.uniform(-0.3, 0.3, 2) * f3, f3, v[1] * f3, -v[0] * f3, 0.0])
        wrenches.append(area.to_world(local))
    return np.array(wrenches)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_theorem_8_1_ncm_feasible_contacts_give_a_zmp_inside_the_hull(seed):
    rng = np.random.default_rng(seed)
    areas = _feet(rng)
    wrenches = _feasible_contact_wrenches(rng, areas)
    about = np.array([0.3, 0.0, 1.0])
    total = sum(shift_wrench(w, a.center, about) for a, w in zip(areas, wrenches, strict=True))
    ige = -total
    check = zmp_constraint(ige, about, areas)
    assert check.satisfied and check.signed_distance >= -1e-12


@settings(max_examples=60, deadline=None)
@given(seeds)
@example(seed=16889953)  # the re-partition unloads the left foot (F3 = -1e-12 N)
def test_theorem_8_2_and_corollary_8_1_uniform_partition(seed):
    """Uniform partitioning puts every NCM point at the ZMP (Theorem 8.2), so at most one of
    two separate areas is NCM-feasible (Corollary 8.1); re-partitioning makes both feasible
    whenever a brute-force LP finds any feasible partition. An area the re-partition leaves
    unloaded (a zero wrench, in every area's closed cone) carries nothing and counts as
    feasible: NCM's ``F3 > 0`` (def. 7.2) is for areas that carry load."""
    rng = np.random.default_rng(seed)
    areas = _feet(rng)
    wrenches = _feasible_contact_wrenches(rng, areas)
    about = np.array([0.3, 0.0, 1.0])
    ige = -sum(shift_wrench(w, a.center, about) for a, w in zip(areas, wrenches, strict=True))
    part = zmp_partition(ige, about, areas)
    assert part.ratios.sum() == pytest.approx(1.0)
    total = sum(shift_wrench(w, a.center, about) for a, w in zip(areas, part.wrenches, strict=True))
    np.testing.assert_allclose(total, -ige, atol=1e-8)
    for area, w in zip(areas, part.wrenches, strict=True):
        np.testing.assert_allclose(ncm_point(area, w), part.zmp, atol=1e-9)
    feasible = [ncm_constraint(a, w).satisfied for a, w in zip(areas, part.wrenches, strict=True)]
    assert sum(feasible) <= 1
    assert brute_repartition_exists(areas, ige, about)
    res = repartition(ige, about, areas)
    assert res.feasible
    load = float(np.abs(ige[:3]).max())
    unloaded = [float(np.abs(w).max()) <= 1e-9 * load for w in res.wrenches]
    assert not all(unloaded)
    for area, w, off in zip(areas, res.wrenches, unloaded, strict=True):
        assert off or ncm_constraint(area, w, tol=5e-5).satisfied


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_repartition_feasible_iff_brute_force_lp(seed):
    """Random IGE wrenches, some infeasible: the QP's verdict matches the brute-force LP."""
    rng = np.random.default_rng(seed)
    areas = _feet(rng)
    about = np.array([0.3, 0.0, 1.0])
    ige = np.r_[
        rng.normal(size=3) * [40, 40, 100] + [0, 0, -700], rng.normal(size=3) * [60, 100, 15]
    ]
    brute = brute_repartition_exists(areas, ige, about)
    res = repartition(ige, about, areas)
    if brute != res.feasible:
        # Only acceptable on the feasibility boundary: the least violation is ~0.
        assert res.violation < 1e-3
    if res.feasible:
        np.testing.assert_allclose(res.residual, 0.0, atol=1e-2)


def test_zmp_margins_of_a_rectangle():
    area = ContactArea.rectangle((0, 0, 0), (0.25, 0.1))
    ige = np.array([0, 0, -700.0, 0, 0, 0])
    m = zmp_margins(ige, (0.02, -0.01, 1.0), [area])
    assert m.plus_x == pytest.approx(0.105) and m.minus_x == pytest.approx(0.145)
    assert m.plus_y == pytest.approx(0.06) and m.minus_y == pytest.approx(0.04)
    outside = zmp_margins(ige, (0.2, 0.0, 1.0), [area])
    assert outside.plus_x == pytest.approx(-0.075) and outside.minus_x == pytest.approx(0.325)
    assert np.isnan(outside.plus_y) and np.isnan(outside.minus_y)
