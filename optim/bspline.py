"""Cubic B-spline joint-angle profiles (the seed's design variables, sec. 2.5 and 5.6).

Every coordinate is ``q(t) = sum_j P_j B_j(t)`` on a clamped, uniform knot vector over
``[0, T]``. At a fixed grid of time nodes the values, velocities and accelerations are linear in
the control points, ``q = B0 P``, ``qd = B1 P``, ``qdd = B2 P``, with constant matrices. A
B-spline lies in the convex hull of its control points, so bounds on the control points bound
the whole profile (joint limits hold between the nodes as well), and a static start or end is a
linear condition on the first or last three control points.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import BSpline

DEGREE = 3


@dataclass(frozen=True)
class SplineGrid:
    """Basis matrices of ``n_control`` cubic B-splines on ``[0, duration]`` at ``n_nodes``."""

    n_control: int
    duration: float
    n_nodes: int

    def __post_init__(self) -> None:
        if self.n_control < DEGREE + 1:
            raise ValueError(f"n_control must be at least {DEGREE + 1}, got {self.n_control}")
        if self.n_nodes < 2 or self.duration <= 0:
            raise ValueError("need at least two nodes and a positive duration")

    @cached_property
    def knots(self) -> NDArray[np.float64]:
        """Clamped uniform knot vector, ``(n_control + degree + 1,)``."""
        inner = np.linspace(0.0, self.duration, self.n_control - DEGREE + 1)
        return np.concatenate([[0.0] * DEGREE, inner, [self.duration] * DEGREE])

    @cached_property
    def times(self) -> NDArray[np.float64]:
        """Time nodes, uniform on ``[0, duration]``, ``(n_nodes,)``."""
        return np.linspace(0.0, self.duration, self.n_nodes)

    def basis(self, times: NDArray[np.float64], derivative: int = 0) -> NDArray[np.float64]:
        """``(len(times), n_control)`` matrix of the basis functions' given derivative."""
        out = np.empty((len(times), self.n_control))
        t = np.clip(times, 0.0, self.duration)
        for j in range(self.n_control):
            coeffs = np.zeros(self.n_control)
            coeffs[j] = 1.0
            spline = BSpline(self.knots, coeffs, DEGREE, extrapolate=False)
            if derivative:
                spline = spline.derivative(derivative)
            values = spline(t)
            out[:, j] = np.nan_to_num(values)
        # BSpline is right-continuous: take the last node's value from the left.
        if derivative == 0:
            out[t >= self.duration, :] = 0.0
            out[t >= self.duration, -1] = 1.0
        else:
            last = BSpline(self.knots, np.eye(self.n_control), DEGREE).derivative(derivative)
            out[t >= self.duration] = last(self.duration - 1e-12)
        return out

    @cached_property
    def b0(self) -> NDArray[np.float64]:
        """Values at the nodes, ``(n_nodes, n_control)``."""
        return self.basis(self.times, 0)

    @cached_property
    def b1(self) -> NDArray[np.float64]:
        """First derivatives at the nodes, ``(n_nodes, n_control)``."""
        return self.basis(self.times, 1)

    @cached_property
    def b2(self) -> NDArray[np.float64]:
        """Second derivatives at the nodes, ``(n_nodes, n_control)``."""
        return self.basis(self.times, 2)

    @cached_property
    def weights(self) -> NDArray[np.float64]:
        """Trapezoidal quadrature weights of the nodes (s), ``(n_nodes,)``."""
        w = np.full(self.n_nodes, self.duration / (self.n_nodes - 1))
        w[[0, -1]] *= 0.5
        return w

    def fit(
        self, values: NDArray[np.float64], times: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Control points ``(n_control, n)`` whose profiles fit ``values`` ``(len(times), n)``."""
        t = self.times if times is None else times
        control, *_ = np.linalg.lstsq(self.basis(t, 0), values, rcond=None)
        return np.asarray(control, dtype=np.float64)
