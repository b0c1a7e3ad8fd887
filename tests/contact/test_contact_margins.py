import importlib
from collections import OrderedDict

import numpy as np
import pytest
from contact_brute import seeds
from hypothesis import given, settings

from predyn.envs.contact import (
    ContactArea,
    check_feasibility,
    stability_margins,
    zmp,
    zmp_constraint,
    zmp_margins,
)
from predyn.envs.contact.margins import MARGIN_COMPONENTS


@settings(max_examples=30, deadline=None)
@given(seeds)
def test_one_horizontal_area_reduces_to_zmp_margins(seed):
    """Tipping margins of one horizontal area = normal force x ZMP distances to the edges:
    raising My by s moves the ZMP by s / Fn along +x, raising Mx moves it along -y."""
    rng = np.random.default_rng(seed)
    area = ContactArea.rectangle(
        (*rng.uniform(-1, 1, 2), 0.0), (rng.uniform(0.1, 0.3), rng.uniform(0.05, 0.15)), mu=0.8
    )
    about = area.center + rng.normal(size=3) * [0.1, 0.1, 0.0] + [0, 0, 1.0]
    ige = np.r_[rng.normal(size=2) * 30, -rng.uniform(300, 900), rng.normal(size=3) * [20, 20, 2]]
    if not zmp_constraint(ige, about, [area]).satisfied:
        return
    z = zmp_margins(ige, about, [area])
    m = stability_margins(ige, about, [area])
    fn = -ige[2]
    np.testing.assert_allclose(
        [m.my_plus, m.my_minus, m.mx_minus, m.mx_plus],
        fn * np.array([z.plus_x, z.minus_x, z.plus_y, z.minus_y]),
        rtol=1e-7,
        atol=1e-6,
    )


def _areas():
    return [
        ContactArea.rectangle((0.0, 0.12, 0.0), (0.25, 0.1), mu=0.8),
        ContactArea.rectangle((0.45, -0.12, 0.0), (0.25, 0.1), mu=0.6),
        ContactArea.rectangle((0.3, 0.3, 0.0), (0.1, 0.08), mu=0.7),
    ]


def test_margins_against_bisection_on_feasibility():
    """Each margin is where feasibility is lost: feasible just inside, infeasible outside."""
    areas = _areas()
    about = np.array([0.25, 0.0, 0.9])
    ige = np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0])
    margins = stability_margins(ige, about, areas).as_array()
    for j, (_, comp) in enumerate(MARGIN_COMPONENTS):
        for sign_idx, sign in enumerate((1.0, -1.0)):
            value = margins[2 * j + sign_idx]
            assert np.isfinite(value) and value > 0
            lo, hi = 0.0, 4 * value + 10.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                trial = ige.copy()
                trial[comp] += sign * mid
                if check_feasibility(trial, about, areas).feasible:
                    lo = mid
                else:
                    hi = mid
            assert value == pytest.approx(0.5 * (lo + hi), rel=1e-5, abs=1e-4)


@settings(max_examples=15, deadline=None)
@given(seeds)
def test_persistent_highs_matches_linprog(seed):
    rng = np.random.default_rng(seed)
    areas = _areas()
    about = np.array([0.25, 0.0, 0.9])
    for _ in range(3):
        ige = np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0]) + rng.normal(size=6) * 20
        fast = stability_margins(ige, about, areas).as_array()
        ref = stability_margins(ige, about, areas, backend="linprog").as_array()
        np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-6)


def test_infeasible_wrench_has_a_negative_margin():
    area = ContactArea.rectangle((0, 0, 0), (0.25, 0.1), mu=0.8)
    ige = np.array([0.0, 0.0, -700.0, 0.0, -140.0, 0.0])  # ZMP 0.2 m behind the centre
    assert zmp(ige, (0, 0, 0), [area])[0] == pytest.approx(-0.2)
    m = stability_margins(ige, (0, 0, 0), [area])
    assert m.my_plus == pytest.approx(700 * (0.125 - (-0.2)))
    assert m.my_minus == pytest.approx(-700 * (0.2 - 0.125))


def test_wall_pair_squeeze_is_unbounded_along_the_normal():
    """Two facing walls: the squeeze is free, so slipping along their normal is bounded but
    the vertical force can grow without limit; the margins stay finite where friction acts."""
    left = ContactArea.rectangle((0, 0.5, 1), (0.1, 0.1), normal=(0, -1, 0), axis=(1, 0, 0), mu=0.8)
    right = ContactArea.rectangle(
        (0, -0.5, 1), (0.1, 0.1), normal=(0, 1, 0), axis=(1, 0, 0), mu=0.8
    )
    m = stability_margins([0, 0, -100.0, 0, 0, 0], (0, 0, 1), [left, right])
    assert np.isinf(m.fx_plus) and np.isinf(m.fx_minus)


def test_active_set_fast_path_matches_linprog_along_a_trajectory():
    """Along a smooth IGE trajectory most steps reuse the last optimal basis (no HiGHS
    call); every step must still equal the from-scratch linprog answer."""
    areas = _areas()
    about = np.array([0.25, 0.0, 0.9])
    t = np.linspace(0.0, 3.0, 40)
    for tk in t:
        ige = np.array(
            [20 * np.sin(tk), -15, -700 - 60 * np.sin(2 * tk), 10 + 40 * np.cos(tk), -25, 4]
        )
        fast = stability_margins(ige, about, areas).as_array()
        ref = stability_margins(ige, about, areas, backend="linprog").as_array()
        np.testing.assert_allclose(fast, ref, rtol=1e-7, atol=1e-6)


def test_non_coplanar_margins_match_linprog_and_bisection():
    """Fig. 11.11 setting (feet plus a hand on a wall behind): both backends agree, and the
    unbounded margin (pushing back: the wall takes any forward push) is reported as inf."""
    feet = [ContactArea.rectangle((0, y, 0), (0.25, 0.1), mu=0.8) for y in (0.1, -0.1)]
    hand = ContactArea.rectangle(
        (-0.8, 0, 1.3), (0.1, 0.08), normal=(1, 0, 0), axis=(0, 0, 1), mu=0.8
    )
    areas = [*feet, hand]
    com = np.array([-0.25, 0.0, 1.0])
    ige = np.array([0.0, 0.0, -735.75, 0.0, 0.0, 0.0])
    fast = stability_margins(ige, com, areas)
    ref = stability_margins(ige, com, areas, backend="linprog")
    np.testing.assert_allclose(fast.as_array(), ref.as_array(), rtol=1e-7)
    assert np.isinf(fast.fx_minus)
    trial = ige.copy()
    trial[0] -= 1e5
    assert check_feasibility(trial, com, areas).feasible
    for value, comp, sign in [(fast.my_plus, 4, 1.0), (fast.fx_plus, 0, 1.0)]:
        inside, outside = ige.copy(), ige.copy()
        inside[comp] += sign * value * (1 - 1e-6)
        outside[comp] += sign * value * (1 + 1e-4)
        assert check_feasibility(inside, com, areas).feasible
        assert not check_feasibility(outside, com, areas).feasible


def test_facet_pool_matches_linprog_along_a_noisy_trajectory():
    """A noisy IGE wrench (as a stochastic policy's accelerations give) moves the optimal
    bases on most steps: the pool of facets, the dual simplex pivots and HiGHS must still give
    the from-scratch answer at every step, also after the areas move."""
    rng = np.random.default_rng(7)
    about = np.array([0.25, 0.0, 0.0])
    base = np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0])
    for shift in (0.0, 0.004):
        areas = [
            ContactArea.rectangle(a.center + [shift, 0, 0], (0.25, 0.1), mu=a.mu)
            for a in _areas()[:2]
        ] + _areas()[2:]
        for _ in range(60):
            ige = base + rng.normal(size=6) * [40, 30, 60, 30, 30, 5]
            fast = stability_margins(ige, about, areas).as_array()
            ref = stability_margins(ige, about, areas, backend="linprog").as_array()
            np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-6)


def test_infeasible_lines_are_nan_as_in_linprog():
    """When no value of a component makes the wrench feasible the margin is nan; the dual
    simplex proves it (a Farkas row) without HiGHS, and must agree with linprog."""
    areas = _areas()
    about = np.array([0.25, 0.0, 0.0])
    rng = np.random.default_rng(9)
    stability_margins(np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0]), about, areas)
    seen_nan = 0
    for _ in range(40):
        ige = np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0]) + rng.normal(size=6) * [
            300,
            300,
            100,
            300,
            300,
            100,
        ]
        fast = stability_margins(ige, about, areas).as_array()
        ref = stability_margins(ige, about, areas, backend="linprog").as_array()
        assert np.array_equal(np.isnan(fast), np.isnan(ref))
        ok = ~np.isnan(ref)
        np.testing.assert_allclose(fast[ok], ref[ok], rtol=1e-6, atol=1e-6)
        seen_nan += int(np.isnan(ref).any())
    assert seen_nan > 0


def test_the_facet_pool_carries_over_when_the_areas_move(monkeypatch):
    """Moved areas (same shapes) keep every stored facet that stays one of the new cone, not
    only the ten LPs' last optimal ones, and the margins still equal linprog's."""
    margins = importlib.import_module("predyn.envs.contact.margins")
    monkeypatch.setattr(margins, "_CACHE", OrderedDict())  # a pool of this test's own
    monkeypatch.setattr(margins, "_LAST", [None])
    rng = np.random.default_rng(4)
    about = np.array([0.25, 0.0, 0.0])
    base = np.array([20.0, -15.0, -700.0, 10.0, -25.0, 4.0])
    areas = _areas()
    for _ in range(100):
        stability_margins(base + rng.normal(size=6) * [40, 30, 60, 30, 30, 5], about, areas)
    lp = margins._LAST[0]
    before = lp.pool_size
    assert before > 20
    moved = [a.placed(a.center + [0.002, 0.001, 0.0], a.e1, a.e3) for a in areas]
    lp.set_pose(moved, about)
    assert lp.pool_size > 10
    assert lp.pool_size >= 0.8 * before
    for _ in range(40):
        ige = base + rng.normal(size=6) * [40, 30, 60, 30, 30, 5]
        fast = stability_margins(ige, about, moved).as_array()
        ref = stability_margins(ige, about, moved, backend="linprog").as_array()
        np.testing.assert_allclose(fast, ref, rtol=1e-6, atol=1e-6)
