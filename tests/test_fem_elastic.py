"""Linear-elastic FEM reference: patch test, mesh import, notch convergence."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("dolfinx")
from mpi4py import MPI  # noqa: E402

from reference_fem.elastic import Fixed, SolverSettings, Traction, solve_elastic  # noqa: E402
from reference_fem.mesh import structured_box, to_fem_mesh  # noqa: E402

COMM = MPI.COMM_WORLD


def test_scene_cell_map_and_tags():
    s = structured_box((1.0, 1.0, 2.0), (2, 2, 4), layers=2)
    fm = to_fem_mesh(s, COMM)
    from reference_fem import compat

    gd = compat.geometry_dofmap(fm.msh)[: fm.num_owned_cells]
    mid = fm.msh.geometry.x[gd].mean(axis=1)
    smid = s.points[s.tetra[fm.scene_cell[: fm.num_owned_cells]]].mean(axis=1)
    assert np.abs(mid - smid).max() < 1e-12  # same cells, only reordered
    tags = np.zeros(fm.msh.topology.index_map(3).size_local + fm.msh.topology.index_map(3).num_ghosts, int)
    tags[fm.cell_tags.indices] = fm.cell_tags.values
    assert np.array_equal(tags[: fm.num_owned_cells], s.cell_tags[fm.scene_cell[: fm.num_owned_cells]])


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("method", ["lu", "cg"])
def test_patch_uniform_stress(degree, method):
    """Rollers on x0, y0, z0; normal tractions on x1 and z1: the exact solution is linear, so
    every element reproduces the uniform stress to solver precision (P1 and P2, LU and CG)."""
    s = structured_box((1.0, 2.0, 3.0), (3, 4, 5))
    fm = to_fem_mesh(s, COMM)
    sol = solve_elastic(
        fm, 30e9, 0.3, [Fixed("x0", (0,)), Fixed("y0", (1,)), Fixed("z0", (2,))],
        [Traction("z1", (0.0, 0.0, 1.0e6)), Traction("x1", pressure_pa=-5.0e5)],
        degree=degree, settings=SolverSettings(method=method, rtol=1e-12),
    )
    target = np.zeros((3, 3))
    target[2, 2], target[0, 0] = 1.0e6, 5.0e5
    # tolerance: CG stops at rtol 1e-12 of the residual; condition number ~1e3 -> ~1e-9 relative
    assert np.abs(sol.cell_stress_pa - target).max() < 1e-7 * 1.0e6


def test_notch_convergence():
    """P2 notch plate at notch mesh sizes 2, 1, 0.5 mm: sigma_xx at the notch root (mean over the
    root generator) converges. The solution is smooth at the root, but the value sits on a
    faceted curved boundary and comes from unstructured tetrahedra, so the observed order is
    not the asymptotic 2 of P2: we accept 0.5..3.5 and require the differences to shrink and the
    Richardson value to lie within 1 % of the finest (the finest changes by ~0.03 % here)."""
    from reference_fem.api import notch_convergence

    conv, sols = notch_convergence((0.002, 0.001, 0.0005), mesh_size_m=0.008, degree=2, comm=COMM)
    f1, f2, f3 = conv.values
    assert abs(f3 - f2) < abs(f2 - f1)
    assert 0.5 < conv.order < 3.5
    assert abs(conv.richardson - f3) < 0.01 * abs(f3)
    # the concentration factor is well above the net-section value (1 MPa * 100/80)
    assert 3.0e6 < conv.richardson < 5.0e6
    mon = sols[-1].extra["line_sxx_pa"]
    assert np.nanargmax(mon) == len(mon) - 1  # sigma_xx peaks at the notch root
