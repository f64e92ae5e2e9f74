"""The observed order of convergence (and any other log-log slope) of a study."""

from __future__ import annotations

import numpy as np


def observed_order(size, value) -> float:
    """Least-squares slope of log(value) against log(size): the observed order of convergence
    of an error against the particle or element size, or a cost exponent against the problem
    size. nan with fewer than two positive, finite values at distinct sizes."""
    h, e = np.asarray(size, float), np.asarray(value, float)
    m = (e > 0) & np.isfinite(e)
    if np.count_nonzero(m) < 2 or np.unique(h[m]).size < 2:
        return float("nan")
    return float(np.polyfit(np.log(h[m]), np.log(e[m]), 1)[0])
