"""Comparison plots of the verification scenes (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from verification.convergence import observed_order  # noqa: E402


def line_plot(path: Path, series: list[dict], xlabel: str, ylabel: str, title: str,
              logx: bool = False, logy: bool = False) -> Path:
    """One axes; each series is a dict with x, y, label and optional style keys (fmt, color)."""
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for s in series:
        style = {"color": s["color"]} if s.get("color") else {}
        ax.plot(s["x"], s["y"], s.get("fmt", "-"), label=s.get("label"), markersize=s.get("ms", 4),
                **style)
    if logx:
        ax.set_xscale("log")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3, which="both")
    if any(s.get("label") for s in series):
        ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def speed_accuracy(path: Path, rows: list[dict], title: str, size_key: str = "size_m") -> Path:
    """Two panels: error against resolution, and error against wall time, one line per method."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4.2))
    for method in sorted({r["method"] for r in rows}):
        rr = sorted((r for r in rows if r["method"] == method), key=lambda r: -r[size_key])
        h = np.array([r[size_key] for r in rr])
        e = np.array([max(abs(r["error"]), 1e-16) for r in rr])
        t = np.array([r["wall_s"] for r in rr])
        label = method
        p = observed_order(h, e)
        if np.isfinite(p):
            label += f" (order {p:.2f})"
        a1.loglog(h, e, "o-", label=label)
        a2.loglog(t, e, "o-", label=method)
    a1.set_xlabel("particle / element size (m)")
    a1.set_ylabel("relative error")
    a1.invert_xaxis()
    a2.set_xlabel("wall time (s)")
    a2.set_ylabel("relative error")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
