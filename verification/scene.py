"""What a verification scene is and what it returns.

A scene module in ``verification/scenes/`` holds one of the paper's set-ups as a small
declarative description (geometry, material, loads, stages, outputs) plus a ``run`` function that
solves it with DLSM and with the FEM reference and compares the two. Each module defines:

``NAME``: the scene's command-line name; ``DESCRIPTION``: one line;
``TOLERANCES``: metric name -> :class:`Tolerance` (the limit used for ``passed`` and *why*);
``run(ctx: RunContext) -> SceneResult``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from dlsm.io import _jsonable

LEVELS = ("test", "quick", "full")


@dataclass(frozen=True)
class Tolerance:
    """An upper limit on a metric and the physical reason for it."""

    limit: float
    reason: str


@dataclass
class RunContext:
    """Everything a scene's ``run`` gets: level, options from the command line, output folder."""

    level: str
    out_dir: Path
    data_path: Path | None = None
    options: dict[str, Any] = field(default_factory=dict)
    solver: str = "explicit"


@dataclass
class MethodStats:
    """Cost figures of one method in one run."""

    wall_s: float
    particles: int | None = None
    bonds: int | None = None
    steps: int | None = None
    dofs: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class SceneResult:
    """The outcome of one scene at one level; ``summary.json`` is this, as JSON."""

    scene: str
    level: str
    metrics: dict[str, Any]
    methods: dict[str, MethodStats]
    tolerances: dict[str, Tolerance]
    files: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    convergence: list[dict[str, Any]] = field(default_factory=list)

    @property
    def checks(self) -> dict[str, bool]:
        """metric -> within its tolerance (a missing or non-finite metric fails)."""
        out = {}
        for name, tol in self.tolerances.items():
            value = self.metrics.get(name)
            out[name] = bool(isinstance(value, (int, float)) and abs(value) <= tol.limit)
        return out

    @property
    def passed(self) -> bool:
        return all(self.checks.values())

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types only (numpy scalars and arrays converted)."""
        return _jsonable({
            "scene": self.scene,
            "level": self.level,
            "passed": self.passed,
            "metrics": self.metrics,
            "methods": {k: v.to_dict() for k, v in self.methods.items()},
            "tolerances": {k: {"limit": t.limit, "reason": t.reason, "ok": self.checks[k]}
                           for k, t in self.tolerances.items()},
            "files": self.files,
            "notes": self.notes,
            "convergence": self.convergence,
        })
