"""A problem (dlsm.problem.spec) by the finite element reference: the same geometry meshed at
the level's element size, the same materials per group, restraints, loads and stages.

Stages and self-weight: reference_fem.staged (incremental Duncan-Chang, mid-increment steps;
linear elastic by superposition); then the loading phase (tractions, pressures, a pseudo-static
acceleration and prescribed displacements ramped in ``load_increments`` steps; one exact
solve when every zone is elastic). A slice is one element thick with u_z = 0 on every node
(plane strain, exact for the slice).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dlsm.geometry.mesh import SceneMesh
from dlsm.problem.geometry import build_geometry, cell_stage
from dlsm.problem.spec import Problem
from reference_fem.elastic import Fixed, PointFixed, SolverSettings, Traction
from reference_fem.staged import Loading, StagedResult, solve_staged


@dataclass
class FEMRun:
    """The staged result (lines after each stage and after the loading), the mesh and the
    wall time (s); ``elastic_first_increment``: the loading solved linear elastic for its first
    increment only (a fracture problem: the reference of the lattice before any bond breaks)."""

    problem: Problem
    level: str
    result: StagedResult
    mesh: SceneMesh
    wall_s: float
    first_increment_only: bool


def fixed_conditions(problem: Problem) -> list[Fixed | PointFixed]:
    """The problem's zero-displacement restraints: face groups and points."""
    return [PointFixed(r.point, r.fixed) if r.point is not None else Fixed(r.group, r.fixed)
            for r in problem.restraints if r.fixed]


def loading(problem: Problem, fraction: float = 1.0) -> Loading:
    """The problem's loads after the stages, at ``fraction`` of their full values."""
    tr, acc = [], np.zeros(3)
    for ld in problem.loads:
        if ld.kind == "traction":
            tr.append(Traction(ld.group, tuple(fraction * v for v in ld.value)))
        elif ld.kind == "pressure":
            tr.append(Traction(ld.group, pressure_pa=fraction * ld.value[0]))
        elif ld.kind == "acceleration":
            acc[ld.axis] += fraction * ld.value[0] * problem.g_pseudo_static
    presc = [Fixed(r.group, tuple(r.displacement_m), tuple(fraction * v for v in r.displacement_m.values()))
             for r in problem.restraints if r.displacement_m]
    n = 1 if fraction < 1.0 else problem.load_increments
    return Loading(tr, presc, tuple(acc), n)


def run(problem: Problem, level: str, comm=None, fem_sub: int = 4) -> FEMRun:
    """Solve ``problem`` at ``level``. A problem with fracture gets its loading's first
    increment only (linear up to the first break: what a continuum without fracture can check)."""
    t0 = time.perf_counter()
    mesh = build_geometry(problem, problem.sizes.mesh_m[level])
    fixed = fixed_conditions(problem)
    first_only = problem.fracture
    frac = 1.0 / problem.load_increments if first_only else 1.0
    res = solve_staged(
        mesh, lambda x, region: cell_stage(problem, mesh, x, region), problem.material(),
        problem.density(), fixed,
        degree=problem.sizes.fem_degree[level], n_sub=fem_sub, comm=comm,
        solver=SolverSettings(), up_axis=problem.vertical, g_m_s2=problem.gravity,
        loading=loading(problem, frac) if problem.has_loading else None)
    return FEMRun(problem, level, res, mesh, time.perf_counter() - t0, first_only)
