"""Contact mechanics: contact areas, NCM and ZMP, re-partitioning, stability margins."""

from predyn.envs.contact.area import ContactArea, InvalidContactArea, shift_wrench
from predyn.envs.contact.feasibility import (
    Feasibility,
    SupportRegion,
    check_feasibility,
    support_region,
)
from predyn.envs.contact.margins import StabilityMargins, margin_array, stability_margins
from predyn.envs.contact.ncm import (
    UNLOADED_SHARE,
    FrictionCheck,
    InfeasibleContact,
    NCMCheck,
    TorsionCheck,
    carries_load,
    friction_constraint,
    ncm_constraint,
    ncm_point,
    torsion_constraint,
    torsion_radius,
)
from predyn.envs.contact.repartition import Repartition, clear_cache, repartition
from predyn.envs.contact.zmp import (
    NonCoplanarAreas,
    ZMPCheck,
    ZMPMargins,
    ZMPPartition,
    support_polygon,
    zmp,
    zmp_constraint,
    zmp_margins,
    zmp_partition,
)

__all__ = [
    "ContactArea",
    "Feasibility",
    "FrictionCheck",
    "InfeasibleContact",
    "InvalidContactArea",
    "NCMCheck",
    "NonCoplanarAreas",
    "Repartition",
    "StabilityMargins",
    "SupportRegion",
    "TorsionCheck",
    "UNLOADED_SHARE",
    "ZMPCheck",
    "ZMPMargins",
    "ZMPPartition",
    "carries_load",
    "check_feasibility",
    "clear_cache",
    "friction_constraint",
    "margin_array",
    "ncm_constraint",
    "ncm_point",
    "repartition",
    "shift_wrench",
    "stability_margins",
    "support_polygon",
    "support_region",
    "torsion_constraint",
    "torsion_radius",
    "zmp",
    "zmp_constraint",
    "zmp_margins",
    "zmp_partition",
]
