"""Contact mechanics: contact areas, NCM and ZMP, re-partitioning, stability margins."""
