"""What a verification scene is and what it returns.

A scene module in ``verification/scenes/`` holds one of the paper's set-ups as a small
declarative description (geometry, material, loads, stages, outputs) plus a ``run`` function that
solves it with DLSM and with the FEM reference and compares the two. Each module defines:

``NAME``: the scene's command-line name; ``DESCRIPTION``: one line;
``TOLERANCES``: metric name -> :class:`Tolerance` (the limit used for ``passed`` and *why*);
``run(ctx: RunContext) -> SceneResult``.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from dlsm.io import jsonable

LEVELS = ("test", "quick", "full")


@dataclass(frozen=True)
class Tolerance:
    """An upper limit on a metric and the physical reason for it."""

    limit: float
    reason: str


# tag -> keyword arguments for dlsm.solvers.explicit.quasi_static (see RunContext.checkpoint)
Checkpoints = Callable[[str], dict[str, Any]]


def no_checkpoints(tag: str) -> dict[str, Any]:
    """The :data:`Checkpoints` of a run outside the runner: no checkpoint kwargs at all."""
    return {}


@dataclass
class RunContext:
    """Everything a scene's ``run`` gets: level, options from the command line, output folder,
    and where its solves checkpoint.

    Checkpoints (``python -m verification run ... --resume``): every ``quasi_static`` call of a
    scene, explicit or implicit, passes ``**ctx.checkpoint(tag)``, with a ``tag`` that
    names that call uniquely within the scene's run and is the same in every run with the
    same level and options (build it from the call's own parameters, e.g. ``"h2.5mm"``,
    ``"sigma3_300kpa_shear"``; never from a counter of wall time or anything random)::

        hist = explicit.quasi_static(st, cond, incs, settings, measure_sets=sets,
                                     **ctx.checkpoint(f"h{h * 1e3:g}mm"))

    A helper that has no ``ctx`` takes a ``ck: Checkpoints = no_checkpoints`` argument (the
    scene's ``run`` passes ``ck=ctx.checkpoint``) and calls ``**ck(tag)``. The build before
    the call must be deterministic (the checkpoint is refused for another lattice, material
    or settings). On ``--resume`` a finished call restores its end state and history from its
    checkpoint and a call that was stopped continues where it stopped, bit for bit. The
    implicit driver (:func:`dlsm.solvers.implicit.quasi_static`) checkpoints after every
    increment (its solves are not interrupted; checkpoint_every_steps is ignored) and resumes
    at the first unfinished one, bit for bit too (its linear system's state, sticky fracture
    mask and GAMG set-up included). Its calls take tags of their own, distinct from the
    explicit calls of the same scene run (both solvers may run in one): triaxial appends
    ``_implicit``, dam-settlement ``..._implicit``. A tag used twice in one run is a
    programming error (ValueError). ``notch.py`` passes ``**ck(f"h{h * 1e3:.4g}mm")``
    through :func:`verification.statics.solve_linear` for its explicit sizes only;
    ``notched_tension.py`` calls ``quasi_static`` once per displacement increment and tags each
    (``f"pull_{k}"``, implicit ``f"pull_{k}_implicit"``; the implicit calls share one
    LinearSystem, which each resumed call restores).

    Disk: each tag keeps a complete checkpoint (the whole state, about 330 bytes per bond)
    until the scene's summary is written, because on resume the scene code between two calls
    reads the state each call left. A loop of many short calls keeps one file per call unless
    it removes what it no longer needs: dam-seismic keeps one tag per stage and deletes a
    chunk's file once the next chunk has finished (at most two per stage).

    checkpoint_dir: None = no checkpoints; checkpoint_every_steps: relaxation steps between
    checkpoints inside an increment (0: only at increment ends); resume: continue from the
    checkpoints found in checkpoint_dir."""

    level: str
    out_dir: Path
    data_path: Path | None = None
    options: dict[str, Any] = field(default_factory=dict)
    solver: str = "explicit"
    checkpoint_dir: Path | None = None
    checkpoint_every_steps: int = 2000
    resume: bool = False
    _tags: set[str] = field(default_factory=set, repr=False)

    def checkpoint(self, tag: str) -> dict[str, Any]:
        """kwargs for ``explicit.quasi_static`` / ``implicit.quasi_static``: checkpoint_path (``checkpoint_dir/TAG.npz``,
        characters other than letters, digits, ``.``, ``_``, ``-`` replaced by ``_``),
        checkpoint_every_steps, resume; {} when this run has no checkpoint_dir."""
        name = re.sub(r"[^A-Za-z0-9._-]", "_", str(tag)).strip(".") or "_"
        if name in self._tags:
            raise ValueError(f"checkpoint tag {tag!r} used twice in one scene run: tags must "
                             "name each quasi_static call uniquely")
        self._tags.add(name)
        if self.checkpoint_dir is None:
            return {}
        return {"checkpoint_path": Path(self.checkpoint_dir) / f"{name}.npz",
                "checkpoint_every_steps": int(self.checkpoint_every_steps),
                "resume": bool(self.resume)}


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
        return jsonable({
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
