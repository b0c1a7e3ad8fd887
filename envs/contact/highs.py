"""HiGHS bindings shared by the re-partition QP and the margin LPs.

scipy bundles HiGHS with pybind11 bindings (``scipy.optimize._highspy._core``, a private
module with the same classes and methods as the public ``highspy`` package: ``HighsLp``,
``HighsHessian``, ``run``, ``getBasis``...). They are preferred: scipy is already a
dependency, and on the 2-core test machine they ran these small warm-started LPs 3-4x faster
than ``highspy`` 1.16 (about 30 against 110-140 us per re-solve, ``benchmarks/contact.py``
problems), whose ``Highs`` also prints a banner. The public ``highspy.Highs`` is used when
scipy's bindings are missing, and ``HIGHS`` is None when neither is installed (callers then
fall back to OSQP or ``scipy.optimize.linprog``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

HIGHS: Any = None
"""The module with ``HighsLp``, ``HighsHessian``, ``HighsModelStatus``... (None: no HiGHS)."""
_NEW_HIGHS: Any = None
try:
    from scipy.optimize._highspy import _core as _scipy_highs

    HIGHS = _scipy_highs
    _NEW_HIGHS = _scipy_highs._Highs
except ImportError:  # pragma: no cover - depends on the scipy build
    try:
        import highspy as _highspy_public

        HIGHS = _highspy_public
        _NEW_HIGHS = _highspy_public.Highs
    except ImportError:
        pass


def new_highs() -> Any:
    """A silent HiGHS instance with presolve off (the models are small and re-solved often)."""
    assert _NEW_HIGHS is not None
    highs = _NEW_HIGHS()
    highs.setOptionValue("output_flag", False)
    highs.setOptionValue("presolve", "off")
    return highs


def colwise(dense: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Column-wise sparse pattern of ``mask`` with the values of ``dense``: start, index, value.

    ``start`` (ncol + 1,) and ``index`` are int32 as HiGHS wants them.
    """
    cols, rows = np.nonzero(mask.T)  # column-major order
    start = np.concatenate([[0], np.cumsum(np.bincount(cols, minlength=dense.shape[1]))])
    return start.astype(np.int32), rows.astype(np.int32), dense[rows, cols]
