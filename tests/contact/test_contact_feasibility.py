import numpy as np
import pytest
from scipy.spatial import ConvexHull

from predyn.envs.contact import ContactArea, check_feasibility, repartition, support_region

G = 9.81
MASS_KG = 75.0


def _feet():
    return [
        ContactArea.rectangle((0.0, 0.1, 0.0), (0.25, 0.1), mu=0.8, name="left_foot"),
        ContactArea.rectangle((0.0, -0.1, 0.0), (0.25, 0.1), mu=0.8, name="right_foot"),
    ]


def test_fig_11_11_leaning_back_needs_the_hand_on_the_wall():
    """Fig. 11.11: CoM behind the heels, feet on the ground, a hand on a wall behind."""
    com = np.array([-0.25, 0.0, 1.0])
    ige = np.array([0.0, 0.0, -MASS_KG * G, 0.0, 0.0, 0.0])  # static: gravity only
    hand = ContactArea.rectangle(
        (-0.8, 0.0, 1.3), (0.1, 0.08), normal=(1, 0, 0), axis=(0, 0, 1), mu=0.8, name="hand"
    )
    without = check_feasibility(ige, com, _feet())
    with_hand = check_feasibility(ige, com, [*_feet(), hand])
    assert not without.feasible and without.violation > 0
    assert with_hand.feasible and with_hand.violation == 0.0
    res = repartition(ige, com, [*_feet(), hand])
    assert res.feasible
    assert res.wrenches[2, 0] > 0  # the wall pushes the hand forward
    assert np.all(res.wrenches[:2, 0] < 0)  # friction at the feet holds them back
    assert not repartition(ige, com, _feet()).feasible
    # Without friction at the feet the wall push cannot be reacted: infeasible again.
    slippery = [ContactArea.rectangle((0.0, y, 0.0), (0.25, 0.1), mu=0.01) for y in (0.1, -0.1)]
    assert not check_feasibility(ige, com, [*slippery, hand]).feasible


def _hull_support(points_xy, dirs):
    return np.max(points_xy @ dirs.T, axis=0)


@pytest.mark.parametrize("force", [(0.0, 0.0, -700.0), (60.0, -40.0, -700.0)])
def test_support_region_of_coplanar_areas_is_their_convex_hull(force):
    areas = [
        *_feet(),
        ContactArea.rectangle((0.5, 0.3, 0.0), (0.12, 0.1), mu=0.8),
        ContactArea.polygon(
            [(0, 0), (0.1, 0), (0.05, 0.08)], (0.3, -0.4, 0.0), (0, 0, 1), (1, 0, 0), 0.8
        ),
    ]
    region = support_region(areas, force, n_directions=48)
    corners = np.vstack([a.world_vertices() for a in areas])[:, :2]
    origin = np.array(
        [np.mean([a.center[0] for a in areas]), np.mean([a.center[1] for a in areas])]
    )
    np.testing.assert_allclose(
        region.support, _hull_support(corners - origin, region.directions), atol=1e-7
    )
    hull = ConvexHull(corners)
    assert ConvexHull(region.polygon[:, :2]).volume == pytest.approx(hull.volume, rel=1e-6)


def test_stairs_region_shifts_the_upper_step_by_height_times_force_ratio():
    """Fig. 11.12: feet on two steps; a horizontal IGE force shifts the upper step's part of
    the region by h Fx / Fz on the lower reference plane (parallel planes, sec. 11.6)."""
    height = 0.18
    lower = ContactArea.rectangle((0.0, 0.1, 0.0), (0.25, 0.1), mu=0.8)
    upper = ContactArea.rectangle((0.35, -0.1, height), (0.25, 0.1), mu=0.8)
    vertical = support_region([lower, upper], (0.0, 0.0, -700.0), n_directions=32)
    assert np.max(vertical.polygon[:, 0]) == pytest.approx(0.475, abs=1e-7)
    pushed = support_region([lower, upper], (-100.0, 0.0, -700.0), n_directions=32)
    shift = height * 100.0 / 700.0
    assert np.max(pushed.polygon[:, 0]) == pytest.approx(0.475 - shift, abs=1e-7)
    assert np.min(pushed.polygon[:, 0]) == pytest.approx(-0.125, abs=1e-7)


def test_support_region_empty_when_friction_cannot_carry_the_force():
    areas = [ContactArea.rectangle((0.0, 0.0, 0.0), (0.25, 0.1), mu=0.2)]
    region = support_region(areas, (500.0, 0.0, -700.0), n_directions=8)
    assert len(region.polygon) == 0
