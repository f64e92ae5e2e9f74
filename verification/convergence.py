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


def size_studies(rows: list[dict], errors: dict[str, str]) -> list[dict]:
    """The DLSM size studies in a scene's convergence rows: one entry per method and error key
    of ``errors`` (key -> what it measures), with the sizes (m, coarse to fine), the errors and
    the observed order. Rows of other studies (increments, pressures) are left out, and so is a
    method with fewer than two sizes."""
    out = []
    methods = dict.fromkeys(r["method"] for r in rows if r["method"].startswith("dlsm-"))
    for method in methods:
        study = sorted((r for r in rows if r["method"] == method and r.get("study", "size") == "size"),
                       key=lambda r: -r["size_m"])
        for key, label in errors.items():
            pts = [(r["size_m"], float(r[key])) for r in study if r.get(key) is not None]
            if len({h for h, _ in pts}) < 2:
                continue
            h, e = zip(*pts)
            out.append({"method": method, "error": label, "sizes_m": list(h), "errors": list(e),
                        "observed_order": observed_order(h, e)})
    return out
