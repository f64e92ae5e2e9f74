"""The small API the verification suite calls: solve a scene, get numpy arrays back.

All functions take SI inputs and return plain numpy arrays (tension positive, Pa, m) in dataclasses;
every rank gets the same sampled arrays (see ``reference_fem.sampling``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import numpy as np

from dlsm.geometry.mesh import SceneMesh
from reference_fem.elastic import (
    Fixed, PointFixed, SolverSettings, Traction, interpolate_expression, solve_elastic,
)
from reference_fem.mesh import FEMMesh, to_fem_mesh
from reference_fem.sampling import eval_function, line_points, sample_lines
from dlsm.problem import notch_material_and_traction, paper_problem



@dataclass
class SceneSolution:
    """A linear-elastic solve of a scene.

    lines: monitoring line name -> {"points", "s_m", "u_m", "stress_pa"} (see sample_lines);
    cell_stress_pa: (n_owned, 3, 3) of this rank's cells; cell_midpoints_m likewise.
    """

    scene: str
    dofs: int
    degree: int
    lines: dict[str, dict[str, np.ndarray]]
    cell_stress_pa: np.ndarray
    cell_midpoints_m: np.ndarray
    timings: dict[str, float]
    extra: dict = field(default_factory=dict)
    fm: FEMMesh | None = None
    u: object = None


def _comm(comm):
    if comm is None:
        from mpi4py import MPI

        return MPI.COMM_WORLD
    return comm


def notch_plate_conditions(problem=None) -> tuple[list, list]:
    """The notch plate's restraints (u_x = 0 on "left" and its point restraints, docs/model.md)
    and its traction on "right", from the notch problem's one definition."""
    from reference_fem.problem import fixed_conditions

    problem = paper_problem("notch") if problem is None else problem
    return fixed_conditions(problem), [Traction("right", notch_material_and_traction(problem)[2])]


def solve_notch_plate(
    mesh_size_m: float = 0.008,
    notch_mesh_size_m: float = 0.001,
    degree: int = 2,
    comm=None,
    settings: SolverSettings = SolverSettings(method="cg"),
    n_line: int = 81,
    line_mesh_size_m: float | None = None,
    scene: SceneMesh | None = None,
    sample_points_m: np.ndarray | None = None,
    problem=None,
) -> SceneSolution:
    """Linear-elastic notch plate on dlsm.geometry's notch_plate mesh; E, nu and the traction
    from the notch problem's one definition (:func:`notch_material_and_traction`, ``problem``).

    ``extra``: "root_sxx_pa" sigma_xx at the notch root (0.1, 0.08, t/2), "root_sxx_mean_pa" its
    mean over 9 points of the root generator (z = 0.1t..0.9t), "line_sxx_pa" sigma_xx along
    "monitor" (both from the stress of the P``degree`` field interpolated into DG ``degree-1``,
    i.e. pointwise, not smoothed), timings of meshing, assembly and solve; with
    ``sample_points_m`` (n, 3), "points_sxx_pa" sigma_xx at those points. ``line_mesh_size_m``:
    the elements along the monitoring line graded down to that size too (dlsm.geometry.scenes.
    notch_plate), for a reference sampled along the line.
    """
    from dlsm.geometry.scenes import notch_plate

    comm = _comm(comm)
    t0 = time.perf_counter()
    if scene is None:
        scene = notch_plate(mesh_size_m=mesh_size_m, notch_mesh_size_m=notch_mesh_size_m,
                            line_mesh_size_m=line_mesh_size_m)
    fm = to_fem_mesh(scene, comm)
    t_mesh = time.perf_counter() - t0
    E, nu, _ = notch_material_and_traction(problem)
    fixed, tractions = notch_plate_conditions(problem)
    sol = solve_elastic(fm, E, nu, fixed, tractions, degree=degree, settings=settings)
    m = sol.model
    sxx = interpolate_expression(m, m.stress(sol.u)[0, 0], "DG", max(degree - 1, 0))
    L = float(scene.meta.get("length_m", 0.2))
    W = float(scene.meta.get("width_m", 0.1))
    R = float(scene.meta.get("notch_radius_m", 0.02))
    t = float(scene.meta.get("thickness_m", 0.01))
    root = np.array([[L / 2, W - R, t / 2]])
    gen = np.column_stack([np.full(9, L / 2), np.full(9, W - R), np.linspace(0.1 * t, 0.9 * t, 9)])
    lines = sample_lines(fm, sol.u, sol.cell_stress_pa, n=n_line)
    mon = lines.get("monitor")
    extra = {
        "root_sxx_pa": float(eval_function(fm, sxx, root)[0, 0]),
        "root_sxx_mean_pa": float(np.mean(eval_function(fm, sxx, gen)[:, 0])),
        "method": sol.meta["method"],
        "iterations": sol.iterations,
        "mesh_size_m": mesh_size_m,
        "notch_mesh_size_m": notch_mesh_size_m,
    }
    if mon is not None:
        extra["line_sxx_pa"] = eval_function(fm, sxx, mon["points"])[:, 0]
    if sample_points_m is not None:
        extra["points_sxx_pa"] = eval_function(fm, sxx, np.asarray(sample_points_m, float))[:, 0]
    return SceneSolution(
        scene.name, sol.dofs, degree, lines, sol.cell_stress_pa, m.cell_midpoints(),
        {"mesh_s": t_mesh, "assembly_s": sol.assembly_s, "solve_s": sol.solve_s}, extra, fm, sol.u,
    )


@dataclass(frozen=True)
class Convergence:
    """Three-level convergence of a scalar on meshes refined by a constant ratio r."""

    h_m: tuple[float, float, float]
    values: tuple[float, float, float]
    ratio: float
    order: float
    richardson: float


def richardson(h_m, values) -> Convergence:
    """Observed order p = ln((f1-f2)/(f2-f3))/ln r and extrapolated f3 + (f3-f2)/(r^p - 1) from
    three values on meshes h1 > h2 > h3 with h1/h2 = h2/h3 = r."""
    h1, h2, h3 = (float(v) for v in h_m)
    f1, f2, f3 = (float(v) for v in values)
    r = h1 / h2
    if abs(h2 / h3 - r) > 1e-6 * r:
        raise ValueError("richardson needs a constant refinement ratio")
    p = float(np.log(abs((f1 - f2) / (f2 - f3))) / np.log(r))
    return Convergence((h1, h2, h3), (f1, f2, f3), r, p, f3 + (f3 - f2) / (r**p - 1.0))


def notch_convergence(notch_sizes_m=(0.002, 0.001, 0.0005), mesh_size_m: float = 0.008, degree: int = 2,
                      comm=None, quantity: str = "root_sxx_mean_pa") -> tuple[Convergence, list[SceneSolution]]:
    """Notch plate at several notch mesh sizes (far field ``mesh_size_m``); observed order and
    Richardson value of ``quantity`` from the three finest."""
    sols = [solve_notch_plate(mesh_size_m, hn, degree, comm) for hn in notch_sizes_m]
    vals = [s.extra[quantity] for s in sols]
    return richardson(notch_sizes_m[-3:], vals[-3:]), sols


def solve_scene_elastic(scene: SceneMesh, E_pa: float, nu: float, fixed: list, tractions: list = (),
                        body_force_n_per_m3=(0.0, 0.0, 0.0), degree: int = 1, comm=None,
                        settings: SolverSettings = SolverSettings(), n_line: int = 101) -> SceneSolution:
    """Generic linear-elastic solve of any SceneMesh with the given conditions."""
    comm = _comm(comm)
    fm = to_fem_mesh(scene, comm)
    sol = solve_elastic(fm, E_pa, nu, list(fixed), list(tractions), body_force_n_per_m3, degree, settings)
    lines = sample_lines(fm, sol.u, sol.cell_stress_pa, n=n_line)
    return SceneSolution(scene.name, sol.dofs, degree, lines, sol.cell_stress_pa, sol.model.cell_midpoints(),
                         {"assembly_s": sol.assembly_s, "solve_s": sol.solve_s}, {"method": sol.meta["method"]}, fm, sol.u)


def sample_points(sol: SceneSolution, points_m: np.ndarray) -> np.ndarray:
    """Displacement (n, 3) at arbitrary points of a solved scene."""
    return eval_function(sol.fm, sol.u, points_m)


__all__ = [
    "SceneSolution", "Convergence", "solve_notch_plate", "notch_convergence", "richardson",
    "solve_scene_elastic", "sample_points", "notch_plate_conditions", "line_points",
]
