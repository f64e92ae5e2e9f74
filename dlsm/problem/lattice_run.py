"""A problem (dlsm.problem.spec) on the DC-DLSM lattice: build, stage, load, solve, read out.

The node lattice with cut cubes (dlsm.lattice.build_lattice boundary "cells") at the level's
particle size; a plane slice holds u_z = 0 everywhere. Stages place particles stress-free and at
rest (displacements count from placement) and ramp their weight in ``increments_per_stage``
steps; then every other load and prescribed displacement is ramped in ``load_increments``
steps. A particle's stage is that of its region and elevation (the nodes on a layer's top
belong to that layer, as a finite element's nodes do). Under mpirun every rank builds, solves
and reads out its own part of the lattice (dlsm.solvers.distributed.lattice_partition): the
line and point read-outs gather their sets' rows alone.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from dlsm import measure
from dlsm.conditions import Conditions
from dlsm.errors import InputError
from dlsm.geometry.mesh import SceneMesh
from dlsm.lattice import Lattice
from dlsm.layout import SERIAL
from dlsm.solvers.distributed import scene_part, set_rows
from dlsm.problem.geometry import build_geometry, cell_stage
from dlsm.problem.spec import Problem
from dlsm.solvers import explicit, implicit
from dlsm.solvers.run import History, Increment
from dlsm.solvers.solve import solve
from dlsm.state import EngineSettings, State, new_state


@dataclass
class LatticeRun:
    """The outcome: the state, its conditions and history, and the read-out: ``lines`` name ->
    {"s" (rows,) m along the line, "x" (rows, 3) where read (tributary centroids), "u" (rows, 3)
    m, the mean of each particle row}; ``points`` name -> u (3,) m."""

    problem: Problem
    level: str
    state: State
    cond: Conditions
    history: History
    mesh: SceneMesh
    measured: list[str]
    wall_s: float
    lines: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    points: dict[str, np.ndarray] = field(default_factory=dict)
    first_lines: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def _per_particle(lat: Lattice, problem: Problem, attr: str, missing: float) -> np.ndarray:
    out = np.full(lat.n_particles, np.nan)
    for m in problem.materials:
        v = getattr(m, attr)
        for g in m.groups:
            out[lat.sets[g]] = missing if v is None else v
    return out


def restrain(cond: Conditions, problem: Problem, layout=SERIAL) -> dict[str, float]:
    """Apply the problem's restraints to ``cond``: fixed components of face groups, point
    restraints at the particle nearest each point (over the ranks of a distributed
    ``layout``), and a displacement control per prescribed component (returned: control
    name -> full displacement, m)."""
    lat = cond.lattice
    controls: dict[str, float] = {}
    for r in problem.restraints:
        if r.point is not None:
            cond.fix_particles(layout.nearest(lat.x0, r.point), r.fixed)
        elif r.fixed:
            cond.fix(r.group, r.fixed)
        for c, value in r.displacement_m.items():
            name = f"{r.group}:{'xyz'[c]}"
            cond.displacement_control(name, r.group, c)
            controls[name] = value
    return controls


def apply_loads(cond: Conditions, problem: Problem) -> list[str]:
    """Add the problem's loads other than gravity to ``cond`` at their full value (factor 1):
    tractions, pressures, pseudo-static accelerations. Returns their load names."""
    names = []
    for i, ld in enumerate(problem.loads):
        name = f"load_{i + 1}"
        if ld.kind == "traction":
            cond.traction(ld.group, ld.value, name)
        elif ld.kind == "pressure":
            cond.pressure(ld.group, ld.value[0], name)
        elif ld.kind == "acceleration":
            a = np.zeros(3)
            a[ld.axis] = ld.value[0] * problem.g_pseudo_static
            cond.body_acceleration(a, name)
        else:
            continue
        names.append(name)
    return names


def particle_stage(problem: Problem, mesh: SceneMesh, lat: Lattice, layout=SERIAL) -> np.ndarray:
    """(N,) each particle's stage; InputError (on every rank) if the stages leave particles
    unplaced."""
    st = cell_stage(problem, mesh, lat.x0, lat.region)
    unplaced = (st < 0) & (np.ones(lat.n_particles, bool) if layout.owned is None else layout.owned)
    n = int(layout.sum(float(np.count_nonzero(unplaced))))
    if n:
        top = layout.max(float(lat.x0[unplaced, problem.vertical].max()) if unplaced.any() else -np.inf)
        raise InputError(f"stage: the stages leave {n} particles unplaced (up to elevation "
                         f"{top:.4g} m)", path=problem.source)
    return st


def build(problem: Problem, level: str) -> tuple[State, Conditions, list[Increment], list[str], SceneMesh]:
    """The state, conditions, increments and measured sets of ``problem`` at ``level``; under
    mpirun each rank's part of them (its particles and one ghost layer, never the whole)."""
    h = problem.sizes.particle_m[level]
    mesh = build_geometry(problem, problem.sizes.mesh_m[level], particle_size_m=h)
    lat, layout = scene_part(mesh, h, "cells")  # under mpirun this rank's part alone
    stage = particle_stage(problem, mesh, lat, layout)
    n_stages = max(len(problem.stages), 1)
    for k in range(n_stages):
        lat.sets[f"stage_{k + 1}"] = np.nonzero(stage == k)[0].astype(np.int64)
    un = _per_particle(lat, problem, "un_star_m", np.inf)
    settings = EngineSettings(fracture=problem.fracture,
                              un_star_m=layout.min(float(np.min(un))) if problem.fracture else None)
    st = new_state(lat, problem.material(), _per_particle(lat, problem, "density_kg_m3", 0.0),
                   settings, active=np.zeros(lat.n_particles, bool))
    st.layout = layout
    if problem.fracture:  # each bond breaks at the smaller u_n* of its two particles' materials
        st.un_star[:] = np.minimum(un[st.bond_i], un[st.bond_j])
    cond = Conditions(lat)
    if mesh.plane_axis is not None:
        cond.fix_particles(np.arange(lat.n_particles), (mesh.plane_axis,))
    controls = restrain(cond, problem, layout)
    g = problem.gravity
    incs: list[Increment] = []
    for k in range(n_stages):
        label = problem.stages[k].name if problem.stages else "self-weight"
        if g > 0.0:
            a = np.zeros(3)
            a[problem.vertical] = -g
            cond.body_acceleration(a, f"weight_{k + 1}", f"stage_{k + 1}")
            cond.factors[f"weight_{k + 1}"] = 0.0
            n = problem.increments_per_stage
            incs += [Increment(factors={f"weight_{k + 1}": j / n}, activate=[f"stage_{k + 1}"] if j == 1 else [],
                               label=f"{label} ({j}/{n})") for j in range(1, n + 1)]
        else:
            incs.append(Increment(activate=[f"stage_{k + 1}"], label=label))
    ramped = apply_loads(cond, problem)
    for name in ramped:  # ramped over the loading increments, after the stages
        cond.factors[name] = 0.0
    if problem.has_loading:
        n = problem.load_increments
        incs += [Increment(factors={k: j / n for k in ramped},
                           displacements_m={k: v * j / n for k, v in controls.items()},
                           label=f"loading ({j}/{n})") for j in range(1, n + 1)]
    measured = sorted({r.group for r in problem.restraints if r.group}
                      | {ld.group for ld in problem.loads if ld.group})
    return st, cond, incs, measured, mesh


def line_rows(x0: np.ndarray, cen: np.ndarray, u: np.ndarray, a: np.ndarray, b: np.ndarray,
              h: float) -> dict[str, np.ndarray]:
    """A line's particles (positions ``x0``, displacements ``u``, (n, 3) in the lattice's
    order) as rows across it, h apart: the coordinate s along a -> b (m), where each row is
    read (the mean of its particles' points ``cen``, measure.displacement_point) and its mean
    displacement."""
    t = (b - a) / np.linalg.norm(b - a)
    s = (x0 - a) @ t
    key = np.round((s - s.min()) / h).astype(np.int64)
    rows = [np.nonzero(key == k)[0] for k in np.unique(key)]
    x = np.array([cen[r].mean(axis=0) for r in rows])
    return {"s": (x - a) @ t, "x": x, "u": np.array([u[r].mean(axis=0) for r in rows])}


def run(problem: Problem, level: str, solver: str, progress: bool = True,
        checkpoint_path=None, resume: bool = False) -> LatticeRun:
    """Build and solve ``problem`` at ``level`` with ``solver`` (explicit | implicit)."""
    t0 = time.perf_counter()
    st, cond, incs, measured, mesh = build(problem, level)
    lat = st.lattice
    qs = explicit.QuasiStaticSettings(tol=1e-5, max_steps=100_000,
                                      ramp_steps=explicit.ramp_for(lat, axis=problem.vertical,
                                                                   layout=st.layout))

    cen = measure.displacement_point(lat)  # where each particle's displacement is read

    def read_lines() -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for name, ends in mesh.lines.items():
            rows = set_rows(st, lat.sets[name], np.hstack([lat.x0, cen, st.u]))
            if rows.shape[0]:
                out[name] = line_rows(rows[:, :3], rows[:, 3:6], rows[:, 6:], ends[0], ends[1],
                                      lat.spacing)
        return out

    # a fracture problem stops after the loading's first increment to read the lines there
    n_load = problem.load_increments if problem.has_loading else 0
    split = len(incs) - n_load + 1 if problem.fracture and n_load > 1 else len(incs)
    hist = History()
    first: dict = {}
    for part, chunk in enumerate((incs[:split], incs[split:])):
        if not chunk:
            continue
        ck = None if checkpoint_path is None else f"{checkpoint_path}.{part}.npz"
        # under mpirun each rank solves its part
        h = solve(st, cond, chunk, solver, explicit_settings=qs,
                  implicit_settings=implicit.ImplicitSettings(tol=1e-5), measure_sets=measured,
                  progress=progress, checkpoint_path=ck,
                  checkpoint_every_steps=2000 if ck else 0, resume=resume)
        hist.extend(h)
        if part == 0 and split < len(incs):
            first = read_lines()
    out = LatticeRun(problem, level, st, cond, hist, mesh, measured, time.perf_counter() - t0)
    out.lines = read_lines()
    out.first_lines = first
    for name in problem.points:
        out.points[name] = set_rows(st, lat.sets[name], st.u)[0].copy()
    return out
