"""Matplotlib PNG plots of contact frames and support regions (top view, world x-y)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from predyn.envs.contact.area import ContactArea  # noqa: E402
from predyn.envs.contact.margins import StabilityMargins  # noqa: E402
from predyn.envs.contact.ncm import ncm_constraint  # noqa: E402


class ContactFrame(NamedTuple):
    """One time frame to plot."""

    areas: Sequence[ContactArea]
    """The active contact areas."""
    wrenches: np.ndarray
    """Contact wrenches about each area centre, world frame, (n, 6)."""
    zmp: np.ndarray | None = None
    """The ZMP (m), (3,), where defined."""
    margins: StabilityMargins | None = None
    """The stability margins of the frame."""


def plot_frames(frames: Sequence[ContactFrame], path: str | Path, title: str = "") -> Path:
    """Write a PNG: polygons with NCM points and ZMPs (top view), and margins over time.

    NCM points are drawn as dots coloured by frame index (crosses when the NCM constraint
    fails); ZMPs as black stars. The lower panel shows the ten margins (sec. 10.6.2) against
    the frame index, tipping in N m and slipping in N on a twin axis.
    """
    out = Path(path)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 9), height_ratios=[3, 2])
    cmap = plt.get_cmap("viridis")
    n = max(len(frames), 1)
    for k, frame in enumerate(frames):
        color = cmap(k / max(n - 1, 1))
        for area, wrench in zip(frame.areas, frame.wrenches, strict=True):
            verts = area.world_vertices()
            closed = np.vstack([verts, verts[:1]])
            top.plot(closed[:, 0], closed[:, 1], color=color, lw=0.8, alpha=0.6)
            check = ncm_constraint(area, wrench, tol=1e-6)
            if np.all(np.isfinite(check.point)):
                marker = "o" if check.satisfied else "x"
                top.plot(check.point[0], check.point[1], marker, color=color, ms=5)
        if frame.zmp is not None:
            top.plot(frame.zmp[0], frame.zmp[1], "*", color="k", ms=8)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x forward (m)")
    top.set_ylabel("y left (m)")
    top.set_title(title or "contact areas, NCM points (o ok, x violated), ZMP (*)")
    margins = [f.margins for f in frames]
    if any(m is not None for m in margins):
        idx = np.arange(len(frames))
        arr = np.array([m.as_array() if m is not None else np.full(10, np.nan) for m in margins])
        names = StabilityMargins._fields
        for j in range(4):
            bottom.plot(idx, arr[:, j], label=names[j])
        bottom.set_ylabel("tipping margins (N m)")
        twin = bottom.twinx()
        for j in range(4, 10):
            twin.plot(idx, arr[:, j], "--", label=names[j])
        twin.set_ylabel("slipping margins (N, N m for mz)")
        bottom.legend(loc="upper left", fontsize=7)
        twin.legend(loc="upper right", fontsize=7)
    bottom.set_xlabel("frame")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def plot_support_region(
    areas: Sequence[ContactArea], region: np.ndarray, path: str | Path, title: str = ""
) -> Path:
    """Write a PNG of the areas (top view, labelled by height) and a support region (k, 3)."""
    out = Path(path)
    fig, ax = plt.subplots(figsize=(7, 6))
    for area in areas:
        verts = area.world_vertices()
        closed = np.vstack([verts, verts[:1]])
        ax.plot(closed[:, 0], closed[:, 1], "b-", lw=1)
        ax.annotate(f"z={area.center[2]:.2f}", area.center[:2], fontsize=8, ha="center")
    if len(region):
        closed = np.vstack([region, region[:1]])
        ax.fill(closed[:, 0], closed[:, 1], color="orange", alpha=0.4, label="support region")
        ax.legend()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.set_title(title or "ZMP-like support region (sec. 11.5-11.6)")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
