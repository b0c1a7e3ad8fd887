"""The seed's walking double-support data (tables 9.12-9.15, D.2) in the project frame."""

import numpy as np
import pytest

from predyn.envs.contact import (
    check_feasibility,
    friction_constraint,
    ncm_constraint,
    repartition,
    shift_wrench,
    torsion_constraint,
    zmp_partition,
)
from predyn.envs.contact.walking_data import N_GRID, thesis_to_project, walking_double_support

DATA = walking_double_support()
CONSISTENT = range(1, N_GRID)  # grid points 2..7 (0-based 1..6)
HIP_HEIGHT_M = 0.95  # assumed height of the hip point (not in the tables)


def hip_point(k):
    """Hip point recovered from the two IGE moments of table 9.12:
    M_zmp - M_hip = (hip - zmp) x F fixes it up to a shift along F; we pick its height."""
    force = DATA.ige_hip[k, :3]
    dm = DATA.ige_zmp[k, 3:] - DATA.ige_hip[k, 3:]
    d0 = np.cross(force, dm) / (force @ force)
    t = (HIP_HEIGHT_M - DATA.zmp[k, 2] - d0[2]) / force[2]
    return DATA.zmp[k] + d0 + t * force


def balance_residual(k, right, left):
    """Sum of both foot wrenches about the D.2 ZMP plus the IGE wrench about it."""
    total = shift_wrench(right, DATA.right_mid[k], DATA.zmp[k])
    total = total + shift_wrench(left, DATA.left_mid[k], DATA.zmp[k])
    return total + DATA.ige_zmp[k]


def test_frame_conversion():
    np.testing.assert_allclose(thesis_to_project([1.0, 2.0, 3.0]), [3.0, 1.0, 2.0])
    # Rear foot behind, front foot ahead, right foot right, ZMP on the ground.
    assert np.all(DATA.right_mid[:, 0] < DATA.left_mid[:, 0])
    assert np.all(DATA.right_mid[:, 1] < 0) and np.all(DATA.left_mid[:, 1] > 0)
    np.testing.assert_allclose(DATA.zmp[:, 2], 0.0)
    # Table 9.12's IGE about the ZMP has no horizontal moment; gravity points down.
    np.testing.assert_allclose(DATA.ige_zmp[:, 3:5], 0.0)
    assert np.all(DATA.ige_zmp[:, 2] < 0)


@pytest.mark.parametrize("k", CONSISTENT)
def test_table_9_13_reproduced_from_tables_9_12_and_d2(k):
    """The ZMP method (eqs. 4.6.3-4.6.7) at the D.2 positions gives table 9.13 back, to the
    rounding of D.2's millimetre positions."""
    right, left = DATA.foot_areas(k)
    part = zmp_partition(DATA.ige_zmp[k], DATA.zmp[k], [right, left], zmp_point=DATA.zmp[k])
    np.testing.assert_allclose(part.wrenches[0], DATA.zmp_method_right[k], atol=0.6)
    np.testing.assert_allclose(part.wrenches[1], DATA.zmp_method_left[k], atol=0.6)
    np.testing.assert_allclose(
        balance_residual(k, DATA.ncm_right[k], DATA.ncm_left[k]), 0, atol=0.6
    )


def test_grid_point_1_of_table_d2_does_not_balance_the_ige_wrench():
    """At grid point 1 the D.2 positions are inconsistent with tables 9.12, 9.13 and 9.15:
    neither the seed's ZMP-method nor its NCM wrenches balance the IGE wrench about the D.2
    ZMP (a ~100 N m roll moment is missing), the ZMP ratios differ from table 9.13's, and the
    D.2 ZMP lies outside the two feet's support polygon, so no feasible partition exists."""
    k = 0
    for right, left in [
        (DATA.ncm_right[k], DATA.ncm_left[k]),
        (DATA.zmp_method_right[k], DATA.zmp_method_left[k]),
    ]:
        assert np.linalg.norm(balance_residual(k, right, left)[3:]) > 50.0
    areas = DATA.foot_areas(k)
    part = zmp_partition(DATA.ige_zmp[k], DATA.zmp[k], list(areas), zmp_point=DATA.zmp[k])
    table_ratio = DATA.zmp_method_right[k, 2] / -DATA.ige_zmp[k, 2]
    assert abs(part.ratios[0] - table_ratio) > 0.05
    assert not check_feasibility(DATA.ige_zmp[k], DATA.zmp[k], list(areas)).feasible
    assert not repartition(DATA.ige_zmp[k], DATA.zmp[k], list(areas)).feasible


@pytest.mark.parametrize("k", range(N_GRID))
def test_table_9_13_violates_ncm_as_corollary_8_1_says(k):
    """Table 9.13 (ZMP method): at every grid point at least one foot violates the NCM
    constraint and at most one satisfies it (the seed's highlighted cells)."""
    right, left = DATA.foot_areas(k)
    ok = [
        ncm_constraint(right, DATA.zmp_method_right[k]).satisfied,
        ncm_constraint(left, DATA.zmp_method_left[k]).satisfied,
    ]
    assert sum(ok) <= 1


def test_table_9_15_is_ncm_feasible_but_needs_friction_above_1_5():
    """The seed's NCM re-partition passes the NCM constraint everywhere (nothing highlighted
    in table 9.15) but its friction ratio |F_t| / F_n exceeds 1.5 on the rear foot."""
    ratios = []
    for k in range(N_GRID):
        right, left = DATA.foot_areas(k)
        for area, wrench in [(right, DATA.ncm_right[k]), (left, DATA.ncm_left[k])]:
            assert ncm_constraint(area, wrench).satisfied
            ratios.append(friction_constraint(area, wrench).ratio)
    assert max(ratios) > 1.5
    assert not all(r <= 0.8 for r in ratios)


@pytest.mark.parametrize("objective", ["wrench_norm", "com_aligned"])
@pytest.mark.parametrize("k", CONSISTENT)
def test_repartition_is_feasible_with_mu_0_8(objective, k):
    """Our re-partition satisfies NCM, the friction cone with mu = 0.8 and the torsion bound
    (7.8.6) at every consistent grid point, where table 9.15 needs mu > 1.5."""
    right, left = DATA.foot_areas(k, mu=0.8)
    res = repartition(DATA.ige_zmp[k], DATA.zmp[k], [right, left], objective, com=hip_point(k))
    assert res.feasible
    np.testing.assert_allclose(balance_residual(k, *res.wrenches), 0.0, atol=1e-2)
    for area, wrench in zip([right, left], res.wrenches, strict=True):
        assert ncm_constraint(area, wrench, tol=5e-5).satisfied
        fric = friction_constraint(area, wrench, tol=1e-3)
        assert fric.cone_satisfied and fric.ratio <= 0.8 + 1e-4
        assert torsion_constraint(area, wrench, tol=1e-3).satisfied


def test_wrench_norm_splits_vertical_force_like_fig_4_12():
    """With the wrench-norm objective the front-foot share of the vertical force follows the
    inverse-distance ratio that Winter's data show (fig. 4.12, D.2 'ratio of dz')."""
    for k in CONSISTENT:
        right, left = DATA.foot_areas(k)
        res = repartition(DATA.ige_zmp[k], DATA.zmp[k], [right, left], "wrench_norm")
        share = res.wrenches[1, 2] / res.wrenches[:, 2].sum()
        d_rear = abs(DATA.right_mid[k, 0] - DATA.zmp[k, 0])
        d_front = abs(DATA.left_mid[k, 0] - DATA.zmp[k, 0])
        assert share == pytest.approx(d_rear / (d_rear + d_front), abs=0.06)


def test_com_aligned_rear_foot_pushes_and_front_foot_brakes():
    """Force plates in double support: the rear (right) foot pushes forward (+x) and the
    front (left) foot brakes (-x). com_aligned shows it at every consistent grid point;
    wrench_norm does not."""
    signs_wn = []
    for k in CONSISTENT:
        right, left = DATA.foot_areas(k)
        res = repartition(
            DATA.ige_zmp[k], DATA.zmp[k], [right, left], "com_aligned", com=hip_point(k)
        )
        assert res.wrenches[0, 0] > 0.0 and res.wrenches[1, 0] < 0.0
        wn = repartition(DATA.ige_zmp[k], DATA.zmp[k], [right, left], "wrench_norm")
        signs_wn.append(wn.wrenches[0, 0] > 0.0 and wn.wrenches[1, 0] < 0.0)
    assert not all(signs_wn)
