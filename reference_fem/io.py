"""Output for ParaView: XDMF (mesh, tags, displacement interpolated to P1, per-cell stress).

P2 displacements are interpolated to P1 first (XDMF writes fields at the mesh's nodes on both
dolfinx 0.5.2 and 0.9); the per-cell stress goes as a DG0 tensor (cell data).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import dolfinx.fem
import dolfinx.io

from reference_fem import compat
from reference_fem.mesh import FEMMesh


def write_xdmf(path: str | Path, fm: FEMMesh, u=None, cell_stress_pa: np.ndarray | None = None,
               time: float = 0.0) -> Path:
    """Write ``path`` (.xdmf + .h5): mesh, facet and cell tags, ``u`` (m) and stress (Pa)."""
    path = Path(path)
    msh = fm.msh
    with dolfinx.io.XDMFFile(msh.comm, str(path), "w") as xf:
        xf.write_mesh(msh)
        fm.facet_tags.name = "facet_tags"
        fm.cell_tags.name = "cell_tags"
        msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
        compat.write_meshtags(xf, fm.cell_tags, msh)
        compat.write_meshtags(xf, fm.facet_tags, msh)
        if u is not None:
            V1 = compat.vector_space(msh, 1)
            u1 = dolfinx.fem.Function(V1)
            u1.interpolate(u)
            u1.name = "displacement_m"
            xf.write_function(u1, time)
        if cell_stress_pa is not None:
            T0 = compat.dg0_space(msh, (3, 3))
            s = dolfinx.fem.Function(T0)
            s.name = "stress_pa"
            n = fm.num_owned_cells
            dofs = compat.dofmap_list(T0)[:n, 0].astype(np.int64)
            s.x.array[(dofs[:, None] * 9 + np.arange(9)[None, :]).ravel()] = np.asarray(cell_stress_pa).reshape(n, 9).ravel()
            s.x.scatter_forward()
            xf.write_function(s, time)
    return path
